"""The result of a solve: output times, the response, nodal and link fields, counters."""

from __future__ import annotations

import json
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

    def save(self, path: str | Path) -> tuple[Path, Path]:
        """Write ``<path>.npz`` (every field) and ``<path>.csv`` (t, load, response).

        Both are written to temporary names first and moved into place, so a
        half-written file never sits under the final name.
        """
        path = Path(path)
        base = path.with_suffix("") if path.suffix in (".npz", ".csv") else path
        base.parent.mkdir(parents=True, exist_ok=True)
        npz, csv = base.with_suffix(".npz"), base.with_suffix(".csv")
        tmp_npz = npz.with_name(npz.name + ".part.npz")
        tmp_csv = csv.with_name(csv.name + ".part")
        np.savez_compressed(tmp_npz, t=self.t, response=self.response, load=self.load,
                            displacement=self.displacement, strain=self.strain,
                            stress=self.stress, method=self.method,
                            scene=self.scene_summary, stats=json.dumps(self.stats.as_dict() if self.stats else {}))
        header = f"# kelvinnet {self.method}: {self.scene_summary}\nt,load,response"
        np.savetxt(tmp_csv, np.column_stack([self.t, self.load, self.response]),
                   delimiter=",", header=header, comments="", fmt="%.17g")
        tmp_npz.replace(npz)
        tmp_csv.replace(csv)
        return npz, csv

    @staticmethod
    def load_npz(path: str | Path) -> dict:
        """Read back what :meth:`save` wrote (as a dict of arrays, ``stats`` as the dict of
        :meth:`SolveStats.as_dict`)."""
        with np.load(Path(path), allow_pickle=False) as f:
            out = {k: f[k] for k in f.files}
        out["stats"] = json.loads(str(out["stats"]))
        return out
