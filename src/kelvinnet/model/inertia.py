"""Nodal mass and viscous damping to ground (DESIGN.md 9.3): the scene's inputs.

A free degree of freedom ``i`` with mass ``m_i > 0`` obeys
``m_i x_i'' + c_i x_i' + f_int,i = F_i`` and carries a velocity unknown ``v_i``; a
massless one with damping ``c_i > 0`` obeys the first-order ``c_i x_i' + f_int,i = F_i``
(a dashpot to ground, no velocity unknown); a massless undamped one stays algebraic
(the overdamped equilibrium).  Clamped and prescribed degrees of freedom are not
unknowns and carry neither.  The assembly's index maps are in
:mod:`kelvinnet.assembly.inertia`.
"""

from __future__ import annotations

import numpy as np

from .checks import check_finite_array

__all__ = ["nodal_values"]


def nodal_values(name: str, value, n_nodes: int) -> np.ndarray | None:
    """``value`` (``None``, one number, or one per node) as a read-only array of
    ``n_nodes`` finite values ``>= 0``; ``None`` when absent or zero everywhere, so that
    a scene given ``mass=0`` is the overdamped model (today's DAE, unchanged).

    Raises
    ------
    ValueError
        Naming ``name``: not real numbers, not finite, negative, or not one value per
        node.
    """
    if value is None:
        return None
    arr = check_finite_array(name, value)
    if arr.ndim == 0:
        arr = np.full(n_nodes, float(arr))
    if arr.shape != (n_nodes,):
        raise ValueError(f"{name} must be one number or one per node ({n_nodes} values), "
                         f"got shape {arr.shape}")
    if np.any(arr < 0):
        bad = int(np.flatnonzero(arr < 0)[0])
        raise ValueError(f"{name} must be >= 0, got {arr[bad]!r} at node {bad}")
    if not np.any(arr > 0):
        return None
    arr = arr.copy()
    arr.setflags(write=False)
    return arr
