"""Cross-check: IDA against Richardson-extrapolated Volterra on the same scene.

The two solvers share the scene, its sympy link kernels and the assembly's index maps;
the memory representation, the time discretisation and the nonlinear solver are
separate: IDA integrates the internal-variable DAE with adaptive BDF, the Volterra
reference the hereditary integral on a fixed trapezoidal grid with its own Newton.
Their agreement is the check.

Usable from tests (:func:`crosscheck`) and from the command line (the console script
``kelvinnet-crosscheck``, i.e. :func:`main`, which the ``kelvinnet`` CLI can also mount
as a subcommand)::

    kelvinnet-crosscheck --net lattice --nx 4 --ny 4 --strain green \\
        --load creep --amplitude 1 --t-off 40 --t-end 80 --dts 0.8,0.4,0.2
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass

import numpy as np

from ..model.checks import check_finite_array, check_positive
from ..model.scene import Scene
from ..solution import SolverError
from ..solve import check_t_eval, solve

__all__ = ["CrossCheck", "crosscheck", "richardson", "observed_order", "main"]


def _rel(a: np.ndarray, ref: np.ndarray) -> float:
    """DESIGN.md error metric: ``max_t |a - ref| / max_t |ref|``."""
    return float(np.max(np.abs(a - ref)) / np.max(np.abs(ref)))


def richardson(coarse: np.ndarray, fine: np.ndarray, refinement: float,
               order: float = 2.0) -> np.ndarray:
    """Eliminate the ``dt^order`` error term from two runs ``dt`` and ``dt/refinement``."""
    return fine + (fine - coarse) / (refinement**order - 1.0)


def observed_order(dts, responses) -> float:
    """Slope of ``log max|f(dt_k) - f(dt_k+1)|`` against ``log dt_k`` (least squares).

    Needs at least three step sizes; with a constant refinement ratio the slope of the
    successive differences is the order of the leading error term.
    """
    dts = np.asarray(dts, dtype=float)
    diffs = [np.max(np.abs(responses[k] - responses[k + 1])) for k in range(len(dts) - 1)]
    return float(np.polyfit(np.log(dts[:-1]), np.log(diffs), 1)[0])


@dataclass(frozen=True, eq=False)
class CrossCheck:
    """What :func:`crosscheck` found.

    Attributes
    ----------
    t : ndarray
        Output times.
    dts : tuple of float
        Volterra steps, coarse to fine.
    volterra : ndarray, shape (len(dts), n_t)
        Volterra responses.
    richardson : ndarray
        Extrapolation of the two finest runs (order 2).
    ida : ndarray
        IDA response at ``rtol``.
    observed_order : float or None
        Slope over ``dts`` (``None`` with two steps).
    richardson_change : float or None
        Relative change of the extrapolation from the previous pair of steps: an
        estimate of its own error (``None`` with two steps).
    finest_rel_diff : float
        Finest Volterra run against IDA.
    max_rel_diff : float
        Richardson estimate against IDA: ``max_t |R - ida| / max_t |ida|``.
    wall_times : dict
    """

    t: np.ndarray
    dts: tuple
    volterra: np.ndarray
    richardson: np.ndarray
    ida: np.ndarray
    observed_order: float | None
    richardson_change: float | None
    finest_rel_diff: float
    max_rel_diff: float
    rtol: float
    wall_times: dict

    def summary(self) -> str:
        order = "n/a" if self.observed_order is None else f"{self.observed_order:.3f}"
        change = "n/a" if self.richardson_change is None else f"{self.richardson_change:.2e}"
        return "\n".join([
            f"Volterra dts: {', '.join(f'{d:g}' for d in self.dts)}; IDA rtol={self.rtol:g}",
            f"observed order (Volterra self-convergence): {order}",
            f"finest Volterra vs IDA (relative):           {self.finest_rel_diff:.3e}",
            f"Richardson Volterra vs IDA (relative):       {self.max_rel_diff:.3e}",
            f"Richardson change from previous pair:        {change}",
            "wall time: " + ", ".join(f"{k} {v:.2f} s" for k, v in self.wall_times.items()),
        ])


def _default_t_eval(scene: Scene, dt: float, n_max: int = 101) -> np.ndarray:
    """Nodes of the coarsest uniform grid (shared by every halving), thinned."""
    from ..solvers.volterra import time_grid
    pieces = scene.load.pieces(scene.t_end)
    nodes = np.unique(np.concatenate(time_grid(pieces, dt)))
    stride = max(1, int(np.ceil(nodes.size / n_max)))
    return nodes[::stride]


def crosscheck(scene: Scene, dts=(0.4, 0.2, 0.1), rtol: float = 1e-12, t_eval=None,
               kernel=None) -> CrossCheck:
    """Run ``scene`` with IDA and with Volterra over ``dts`` and compare.

    Parameters
    ----------
    scene : Scene
    dts : sequence of float
        Decreasing Volterra steps (uniform grid), at least two; a constant refinement
        ratio (e.g. halvings) makes the observed order meaningful.  For Richardson
        extrapolation the output times must be grid points of every run: the default
        ``t_eval`` takes the nodes of the coarsest grid, which every halving contains.
    rtol : float
        IDA relative tolerance.
    t_eval : array_like, optional
        Output times.
    kernel : callable, optional
        Volterra kernel (default: the scene's spectrum).  With e.g. a
        :class:`~kelvinnet.BoxSpectrum` and a scene holding its :func:`~kelvinnet.fit_prony`
        fit, the difference measures the fit.

    Returns
    -------
    CrossCheck
    """
    if not isinstance(scene, Scene):
        raise ValueError(f"scene must be a kelvinnet.Scene, got {type(scene).__name__}")
    dts = check_finite_array("dts", dts).reshape(-1)
    if dts.size < 2:
        raise ValueError(f"dts must hold at least two steps, got {dts.tolist()}")
    if np.any(dts <= 0) or np.any(np.diff(dts) >= 0):
        raise ValueError(f"dts must be positive and strictly decreasing, got {dts.tolist()}")
    rtol = check_positive("rtol", rtol)
    t = _default_t_eval(scene, float(dts[0])) if t_eval is None else check_t_eval(scene, t_eval)
    walls = {}
    runs = []
    for dt in dts:
        w0 = time.perf_counter()
        runs.append(solve(scene, method="volterra", dt=float(dt), t_eval=t,
                          kernel=kernel).response)
        walls[f"volterra dt={dt:g}"] = time.perf_counter() - w0
    w0 = time.perf_counter()
    ida = solve(scene, method="ida", rtol=rtol, t_eval=t).response
    walls["ida"] = time.perf_counter() - w0
    V = np.array(runs)
    R = richardson(V[-2], V[-1], dts[-2] / dts[-1])
    order = observed_order(dts, V) if dts.size >= 3 else None
    change = None
    if dts.size >= 3:
        R_prev = richardson(V[-3], V[-2], dts[-3] / dts[-2])
        change = _rel(R_prev, R)
    return CrossCheck(t=t, dts=tuple(float(d) for d in dts), volterra=V, richardson=R,
                      ida=ida, observed_order=order, richardson_change=change,
                      finest_rel_diff=_rel(V[-1], ida), max_rel_diff=_rel(R, ida),
                      rtol=rtol, wall_times=walls)


# -- command line ---------------------------------------------------------------------
def _scene_from_args(args) -> Scene:
    from ..model import loads, network
    from ..model.spectrum import Prony
    if args.net == "device":
        net = network.device()
    elif args.net == "chain":
        net = network.chain(args.n)
    else:
        net = network.lattice(args.nx, args.ny)
    if args.load == "creep":
        load = loads.OnOff(args.amplitude, 0.0, args.t_off)
    elif args.load == "step":
        load = loads.Step(args.amplitude)
    elif args.load == "triangle":
        load = loads.Triangle(args.amplitude, args.period)
    else:
        load = loads.Cosine(args.amplitude, args.omega)
    return Scene(net, Prony.paper(args.reading), load, strain=args.strain,
                 energy=args.energy, control=args.control, t_end=args.t_end)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="kelvinnet-crosscheck",
        description="Compare IDA with Richardson-extrapolated Volterra on one scene "
                    "(paper spectrum).")
    p.add_argument("--net", choices=["device", "chain", "lattice"], default="device")
    p.add_argument("--n", type=int, default=4, help="chain length")
    p.add_argument("--nx", type=int, default=4)
    p.add_argument("--ny", type=int, default=4)
    p.add_argument("--strain", choices=["linear", "green", "stretch"], default="linear")
    p.add_argument("--energy", default="quadratic", help="quadratic | fung")
    p.add_argument("--control", choices=["force", "displacement"], default="force")
    p.add_argument("--load", choices=["creep", "step", "triangle", "cosine"], default="creep")
    p.add_argument("--amplitude", type=float, default=1.0,
                   help="load amplitude (the slope for --load triangle)")
    p.add_argument("--t-off", type=float, default=40.0, help="creep: load removal time")
    p.add_argument("--period", type=float, default=20.0, help="triangle period")
    p.add_argument("--omega", type=float, default=0.5, help="cosine angular frequency")
    p.add_argument("--reading", choices=["3^n", "3n"], default="3^n")
    p.add_argument("--t-end", type=float, default=80.0)
    p.add_argument("--dts", default="0.4,0.2,0.1", help="comma-separated Volterra steps")
    p.add_argument("--rtol", type=float, default=1e-12, help="IDA relative tolerance")
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit status (2: bad input, 1: solver failure)."""
    parser = _parser()
    args = parser.parse_args(argv)  # argparse itself exits with status 2 on bad syntax
    try:
        try:
            dts = [float(s) for s in args.dts.split(",") if s.strip()]
        except ValueError:
            raise ValueError(f"dts must be comma-separated numbers, got {args.dts!r}") from None
        report = crosscheck(_scene_from_args(args), dts=dts, rtol=args.rtol)
    except ValueError as exc:
        print(f"kelvinnet.crosscheck: error: {exc}", file=sys.stderr)
        return 2
    except SolverError as exc:
        print(f"kelvinnet.crosscheck: solver failed: {exc}", file=sys.stderr)
        return 1
    print(report.summary())
    return 0
