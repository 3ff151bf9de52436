"""The result of a solve: output times, the response, nodal and link fields, counters."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import SolverError  # noqa: F401  (re-exported: it used to live here)

__all__ = ["Solution", "SolveStats", "SolverError"]


@dataclass(frozen=True)
class SolveStats:
    """Counters of one solve, with one meaning on every method.

    Attributes
    ----------
    method : str
        The method and path that ran (``"ida/embedded"``, ``"ida/schur"``,
        ``"ida/sparse"``, ``"ida/static"``, ``"volterra"``, ``"recursion"``,
        ``"reduced/RK45"``, ...).
    unknowns : int
        Size of the system the method integrates: the DAE ``[x, Q]`` on IDA and the
        recursion, the free displacements on Volterra (the history integral replaces
        ``Q``), the internal variables ``Q`` on the reduced ODE.
    steps : int
        Accepted time steps (for the fixed-step methods, panels of positive width; the
        re-equilibration at a load jump is a restart, not a step).
    residual_evals : int
        Evaluations of the integrated system's residual or right-hand side by the
        integrator (IDA: not those inside difference-quotient Jacobian products, which
        ``extra["product_residual_evals"]`` counts where they occur).
    jacobian_evals : int
        Evaluations of a Jacobian or tangent stiffness, including the per-link
        derivatives a preconditioner setup evaluates and the restart Newton's tangents.
    factorizations : int
        Every factorization of a Newton, iteration or displacement matrix in the solve,
        the restarts' included.
    restarts : int
        Load breakpoints crossed with a restart from a consistent state (those the
        embedded driver carries IDA on across, on a dynamic scene, are
        ``extra["joined"]``).
    wall_time : float
        Seconds of wall time for the whole solve, assembly included.
    extra : dict
        Per-method counters and choices: the IDA linear-solver path and why the
        embedded driver did not run (``embedded_unavailable``, ``embedded_retry``),
        Volterra's grid and steps (``grid``, ``dt``, ``ratio``, ``dt_min``, ``dt_max``),
        Newton iterations, and so on.
    """

    method: str
    unknowns: int
    steps: int = 0
    residual_evals: int = 0
    jacobian_evals: int = 0
    factorizations: int = 0
    restarts: int = 0
    wall_time: float = 0.0
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        """Every counter in one dict (``extra`` as a dict under ``"extra"``), for JSON."""
        out = {k: getattr(self, k) for k in ("method", "unknowns", "steps", "residual_evals",
                                              "jacobian_evals", "factorizations", "restarts",
                                              "wall_time")}
        out["extra"] = dict(self.extra)
        return out


@dataclass(frozen=True, eq=False)
class Solution:
    """Output of :func:`kelvinnet.solve`.

    Attributes
    ----------
    t : ndarray, shape (n_t,)
        Output times.
    response : ndarray, shape (n_t,)
        Force control: mean displacement of the loaded nodes along the load direction.
        Displacement control: total reaction force on the loaded nodes along it.
        With load groups: the first group's response (``responses[:, 0]``).
    displacement : ndarray, shape (n_t, n_nodes, dim), or None
    strain, stress : ndarray, shape (n_t, n_links), or None
        Link strain ``e`` and link stress ``s = sigma_e(e) - sum_n Q_n``.  A solve with
        ``keep=`` other than ``"all"`` holds them only at the kept output times
        (``t[kept.times]``) on the kept nodes and links (``kept.nodes``,
        ``kept.links``), and a field it did not keep at all is ``None``.
    load : ndarray, shape (n_t,) or (n_t, n_groups)
        The load value at each output time (right limit at a breakpoint); with load
        groups one column per group.
    stats : SolveStats
        Counters with one meaning on every method, per-method ones in ``stats.extra``.
    method : str
    scene_summary : str
    network : Network or None
        The scene's network (positions, links, supports, loaded nodes): what
        :meth:`save`, :meth:`save_vtk` and :meth:`to_xarray` write as geometry.
        :func:`kelvinnet.solve` fills it in.
    control : str
        ``"force"`` or ``"displacement"`` (what ``response`` and ``load`` mean).
    kept : Kept or None
        What the solve kept (:class:`kelvinnet.Kept`: output-time indices, nodes,
        links, ``describe()``); ``None`` on a Solution built by hand means every field.
    responses : ndarray, shape (n_t, n_groups) or None
        Every load group's response, as ``response`` for its own control: the mean
        displacement of its nodes along its unit vectors (force control), or the
        total reaction on them along those vectors (displacement control).  One
        column for a scene with one load.
    reactions : ndarray, shape (n_t, n_held) or None
        At every clamped or prescribed degree of freedom, the internal force there
        (the sum of the link forces ``s_k de_k/dx``): the force the support or the
        prescribed motion applies to the node.  With the applied forces ``F`` it
        balances: ``sum(reactions) + sum(F) = 0`` per axis at every time.
    reaction_dofs : ndarray of int, shape (n_held, 2) or None
        ``(node, axis)`` of each column of ``reactions``, ascending in
        ``node * dim + axis``.
    controls : tuple of str
        Each load group's control (one entry for a scene with one load).
    velocity : ndarray, shape (n_t, n_nodes, dim), or None
        Nodal velocities of a scene with mass (``None`` without): the velocity unknown
        ``v`` on every massed free degree of freedom, ``0`` on clamped ones, and NaN on
        the rest (massless or prescribed), which carry no velocity unknown.
    """

    t: np.ndarray
    response: np.ndarray
    displacement: np.ndarray
    strain: np.ndarray
    stress: np.ndarray
    load: np.ndarray
    stats: SolveStats | None = None
    method: str = ""
    scene_summary: str = ""
    network: object = None
    control: str = ""
    kept: object = None
    responses: np.ndarray | None = None
    reactions: np.ndarray | None = None
    reaction_dofs: np.ndarray | None = None
    controls: tuple = ()
    velocity: np.ndarray | None = None

    def save(self, path: str | Path, fields: bool = False,
             units: dict[str, str] | None = None) -> tuple[Path, Path]:
        """Write ``<path>.npz`` (every field and the geometry) and ``<path>.csv``.

        Parameters
        ----------
        path : str or Path
            Base name; a ``.npz`` or ``.csv`` suffix is dropped.
        fields : bool, default False
            Also write ``<path>.nodes.csv`` (one row per output time and node: ``t, node,
            x, y[, z], u_x, u_y[, u_z]``, and ``v_x, ...`` where the scene has mass)
            and ``<path>.links.csv`` (``t, link, a, b, strain, stress``).
        units : dict, optional
            Spell out the units in the column table, e.g. ``{"time": "s", "length": "mm",
            "modulus": "N mm"}``; default the model's own ``[time]``, ``[length]``,
            ``[modulus]``.

        Returns
        -------
        (npz, csv) : tuple of Path

        Notes
        -----
        ``<path>.csv`` has the columns ``t, load, response`` (with load groups: the first
        group's) and one header row (so ``pandas.read_csv`` reads it as it is); with
        load groups ``<path>.groups.csv`` has ``t, group, load, response`` for every
        group; with ``fields=True``, ``<path>.reactions.csv`` has ``t, node, axis,
        reaction`` for every clamped or prescribed dof.  ``<path>.columns.csv`` lists
        every column written, its meaning and unit (docs/data.md).  The ``.npz`` holds
        ``t, load, response, responses, reactions, reaction_dofs, controls,
        displacement, strain, stress, method, scene, control, stats`` (and
        ``velocity`` where the scene has mass) and, from the
        network, ``positions, links, fixed, loaded, direction, dim``.  Nothing is
        moved into place until every file is complete; a write error removes the
        temporaries and raises ``OSError`` naming the file.
        """
        from .export import save
        return save(self, path, fields=fields, units=units)

    def save_vtk(self, directory: str | Path, name: str = "solution") -> Path:
        """Write a ParaView time series: ``<name>_0000.vtu``... per output time and a
        ``<name>.pvd`` index with the times; returns the ``.pvd`` path.

        Each ``.vtu`` holds the network as line cells at the reference positions, the
        point fields ``displacement`` (3 components, zero-padded in 1-D and 2-D; use
        ParaView's Warp By Vector), ``fixed`` (clamped axes per node), ``loaded`` (0/1),
        ``reaction`` (3 components, zero at free dofs) and, where the scene has mass,
        ``velocity``; and the cell fields ``strain`` and
        ``stress``.  Written directly (VTK XML, base64 binary, exact float64).
        """
        from .export import save_vtk
        return save_vtk(self, directory, name)

    def to_xarray(self, units: dict[str, str] | None = None):
        """The solution as an ``xarray.Dataset`` (needs xarray: ``kelvinnet[xarray]``).

        Dimensions ``time, node, link, axis`` (and ``end`` for the link table); every
        variable has ``long_name`` and ``units`` attributes (``units`` as in :meth:`save`).
        """
        from .export import to_xarray
        return to_xarray(self, units)

    @staticmethod
    def load_npz(path: str | Path) -> dict:
        """Read back what :meth:`save` wrote (as a dict of arrays and ``stats``)."""
        from .export import load_npz
        return load_npz(path)
