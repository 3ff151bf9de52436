"""Index maps of a scene's load groups (:mod:`kelvinnet.model.groups`) on the dofs.

The load value of such a scene is one number per group.  Force groups enter the
residual through a force matrix (free dofs x groups); displacement groups prescribe
dofs, each with its group and coefficient (the vector component there).  The
response of every group comes from one weight matrix (full dofs x groups): the mean
displacement along the group's unit vectors (force control) or the total reaction
along them (displacement control).
"""

from __future__ import annotations

import numpy as np

__all__ = ["GroupMaps"]


class GroupMaps:
    """What :class:`~kelvinnet.assembly.Assembly` needs of a scene's load groups.

    Attributes
    ----------
    is_force : ndarray of bool, shape (n_groups,)
    prescribed_dofs, prescribed_group, prescribed_coef : ndarray
        The prescribed dofs (ascending), the group of each and its coefficient:
        ``u[prescribed_dofs] = prescribed_coef * value[prescribed_group]``.
    force_full : ndarray, shape (n_dofs, n_groups)
        Force per unit group value on every dof (zero columns for displacement groups).
    response_matrix : ndarray, shape (n_dofs, n_groups)
        Response weights of each group on the full dofs.
    """

    def __init__(self, groups, n_nodes: int, dim: int) -> None:
        n_dofs, n_g = n_nodes * dim, len(groups)
        self.is_force = np.array([g.control == "force" for g in groups])
        self.force_full = np.zeros((n_dofs, n_g))
        self.response_matrix = np.zeros((n_dofs, n_g))
        dofs, group, coef = [], [], []
        for j, g in enumerate(groups):
            dof = g.dof_node * dim + g.dof_axis
            if g.control == "force":
                self.force_full[dof, j] = g.dof_coef
                self.response_matrix[dof, j] = g.dof_unit / g.nodes.size
            else:
                self.response_matrix[dof, j] = g.dof_unit
                dofs.append(dof)
                group.append(np.full(dof.size, j))
                coef.append(g.dof_coef)
        if dofs:
            dofs, group, coef = (np.concatenate(a) for a in (dofs, group, coef))
            order = np.argsort(dofs)
            self.prescribed_dofs = dofs[order].astype(np.int64)
            self.prescribed_group = group[order].astype(np.int64)
            self.prescribed_coef = coef[order].astype(float)
        else:
            self.prescribed_dofs = np.zeros(0, dtype=np.int64)
            self.prescribed_group = np.zeros(0, dtype=np.int64)
            self.prescribed_coef = np.zeros(0)
