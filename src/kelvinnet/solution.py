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
        Load breakpoints crossed (each a restart from a consistent state).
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
    displacement : ndarray, shape (n_t, n_nodes, dim)
    strain, stress : ndarray, shape (n_t, n_links)
        Link strain ``e`` and link stress ``s = sigma_e(e) - sum_n Q_n``.
    load : ndarray, shape (n_t,)
        The load value at each output time (right limit at a breakpoint).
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
        ``<path>.csv`` has the columns ``t, load, response`` and one header row (so
        ``pandas.read_csv`` reads it as it is); ``<path>.columns.csv`` lists every column
        written, its meaning and unit (docs/data.md).  The ``.npz`` holds ``t, load,
        response, displacement, strain, stress, method, scene, control, stats`` (and
        ``velocity`` where the scene has mass) and, from
        the network, ``positions, links, fixed, loaded, direction, dim``.  Nothing is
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
        ParaView's Warp By Vector), ``fixed`` (clamped axes per node), ``loaded`` (0/1)
        and, where the scene has mass, ``velocity``; and the cell fields ``strain`` and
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
