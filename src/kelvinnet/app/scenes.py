"""The paper's scenes (creep, moduli, hysteresis, strain map) and scenes read from TOML.

Every built-in scene is described by a :class:`Params` (plain, picklable values), run by
``run_<scene>(params, ...)`` and returns a :class:`SceneResult`: tables (written as CSV),
numbers (written as JSON / Markdown) and the data a figure needs.  Choices the paper
leaves open are made here and stated in the result's ``notes``.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..analysis import moduli as analysis
from ..model.groups import LoadGroup
from ..model.keep import KEEP_CHOICES, Keep
from ..model.loads import Cosine, Load, OnOff, Step, Table, Triangle, _affine
from ..model.material import Material
from ..model.network import Network, chain, device, lattice
from ..model.scene import Scene
from ..solve import solve
from ..model.spectrum import Prony
from .sweep import sweep

__all__ = ["SCENES", "SCENE_OPTIONS", "Params", "SceneResult", "SceneFileError", "ModulusTask",
           "SolverOptions", "PulseTriangle", "build_network", "paper_spectrum",
           "static_compliance", "run_scene", "read_scene_file", "run_creep", "run_moduli",
           "parse_keep",
           "run_hysteresis", "run_strainmap", "run_custom", "output_times"]

SCENES = ("creep", "moduli", "hysteresis", "strainmap")

_SOLVER_FIELDS = frozenset({"method", "rtol", "dt", "grid"})
#: The :class:`Params` fields each built-in scene uses; a scene file or command line
#: that sets any other is refused.
SCENE_OPTIONS: dict[str, frozenset] = {
    "creep": frozenset({"size", "reading", "strain", "energy", "control", "amplitude",
                        "quick"}) | _SOLVER_FIELDS,
    "moduli": frozenset({"size", "reading", "strain", "energy", "control", "omegas",
                         "lattice_points", "quick"}) | _SOLVER_FIELDS,
    "hysteresis": frozenset({"size", "reading", "strain", "energy", "period", "cycles",
                             "quick"}) | _SOLVER_FIELDS,
}
# the strain map draws every field at its last peak: it keeps every field
SCENE_OPTIONS["strainmap"] = SCENE_OPTIONS["hysteresis"]
# what to keep (keep= of kelvinnet.solve): the scenes that read only the response
SCENE_OPTIONS["creep"] |= {"keep"}
SCENE_OPTIONS["hysteresis"] |= {"keep"}

#: the keys of a keep specification (the fields of kelvinnet.Keep)
KEEP_KEYS = ("times", "nodes", "links", "path")


def parse_keep(value, where: str = "keep"):
    """``keep=`` of :func:`kelvinnet.solve` from a command-line text or a TOML value.

    ``"all"``, ``"response"``, or ``"times=0,40,80;nodes=3,7;links=0-5;path=DIR"``:
    ``key=value`` pairs separated by ``;``, each value a comma-separated list (``a-b``
    an inclusive range of indices; ``all`` for every node or link); a TOML table takes
    the same keys with lists.  Returns the string or a :class:`kelvinnet.Keep`; a
    ``ValueError`` starting with ``where`` otherwise.  Whether the times are output
    times and the indices in range is checked by the solve, before any work.
    """
    if value is None or isinstance(value, Keep):
        return value
    if isinstance(value, str):
        text = value.strip()
        if text in KEEP_CHOICES:
            return text
        if "=" not in text:
            raise ValueError(f"{where}: {value!r} is not one of {', '.join(KEEP_CHOICES)} "
                             "or a spec like 'times=0,40;nodes=3,7;links=0-5;path=DIR'")
        parts: dict[str, Any] = {}
        for item in text.split(";"):
            if not item.strip():
                continue
            key, sep, rest = (x.strip() for x in item.partition("="))
            if not sep or key not in KEEP_KEYS:
                raise ValueError(f"{where}: {item.strip()!r} is not key=value with a key "
                                 f"of {', '.join(KEEP_KEYS)}")
            if key in parts:
                raise ValueError(f"{where}: {key!r} is given twice")
            parts[key] = rest
    elif isinstance(value, dict):
        parts = dict(value)
        for key in parts:
            if key not in KEEP_KEYS:
                raise ValueError(f"{where}: unknown key {key!r}; known: {', '.join(KEEP_KEYS)}")
    else:
        raise ValueError(f"{where}: must be {', '.join(KEEP_CHOICES)} or a spec, got "
                         f"{type(value).__name__}")
    if not parts:
        raise ValueError(f"{where}: an empty spec keeps nothing it can name; give "
                         "'response' for the response only")
    kw: dict[str, Any] = {}
    for key, v in parts.items():
        if key == "path":
            if not isinstance(v, str) or not v:
                raise ValueError(f"{where}: path must be a directory name, got {v!r}")
            kw[key] = v
        elif v == "all" and key != "times":
            kw[key] = "all"
        else:
            kw[key] = _keep_list(v, key, where)
    return Keep(**kw)


def _keep_list(v, key: str, where: str) -> list:
    items = [x.strip() for x in v.split(",")] if isinstance(v, str) else v
    if not isinstance(items, list) or not items or any(x == "" for x in items):
        raise ValueError(f"{where}: {key} must be a non-empty comma-separated list, got {v!r}")
    out: list = []
    for x in items:
        try:
            if key == "times":
                t = float(x)
                if isinstance(x, bool) or not math.isfinite(t):
                    raise ValueError
                out.append(t)
            elif isinstance(x, str) and re.fullmatch(r"\d+-\d+", x):
                lo, hi = (int(y) for y in x.split("-"))
                if hi < lo:
                    raise ValueError
                out.extend(range(lo, hi + 1))
            else:
                if isinstance(x, bool) or (isinstance(x, float) and not x.is_integer()):
                    raise ValueError
                i = int(x)
                if i < 0 or (isinstance(x, str) and not x.isdigit()):
                    raise ValueError
                out.append(i)
        except (TypeError, ValueError):
            what = "finite numbers (output times)" if key == "times" else \
                "indices (integers >= 0, or ranges a-b)"
            raise ValueError(f"{where}: {key} must be {what}, got {x!r}") from None
    return out

#: The paper's instantaneous elastic deformation in the creep test ("about 6e-4 units").
PAPER_CREEP_JUMP = 6e-4
#: The paper's triangle-wave slope, force per node per second.
PAPER_SLOPE = 1.0 / (2.0 * math.pi)


class SceneFileError(ValueError):
    """A scene file that cannot be read; the message names the file and the key."""


#: The options each method takes (besides ``method``); any other is refused by name.
METHOD_OPTIONS: dict[str, tuple[str, ...]] = {
    "ida": ("rtol", "atol", "linsolver"),
    "volterra": ("dt", "grid", "ratio"),
    "recursion": ("dt",),
    "reduced": ("rtol", "atol", "integrator"),
}
#: Options a fixed-step method cannot run without.
METHOD_REQUIRES: dict[str, tuple[str, ...]] = {"volterra": ("dt",), "recursion": ("dt",)}


@dataclass(frozen=True)
class SolverOptions:
    """A method and the options it takes, checked against each other before any work.

    ``None`` means "not given" (the method's default).  ``rtol`` and ``atol`` belong to
    the adaptive methods (``ida``, ``reduced``); ``dt``, ``grid`` (``"uniform"`` or
    ``"geometric"``) and ``ratio`` to the fixed-step ones.
    """

    method: str = "ida"
    rtol: float | None = None
    atol: float | None = None
    dt: float | None = None
    grid: str | None = None
    ratio: float | None = None
    linsolver: str | None = None
    integrator: str | None = None
    #: ``keep=`` of :func:`kelvinnet.solve` (every method takes it): see :func:`parse_keep`
    keep: Any = None

    def given(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)
                if f.name != "method" and getattr(self, f.name) is not None}

    def check(self, where: str = "") -> None:
        """``ValueError`` naming an option the method does not take or needs."""
        if self.method not in METHOD_OPTIONS:
            raise ValueError(f"{where}unknown method {self.method!r}; choose one of "
                             f"{', '.join(METHOD_OPTIONS)}")
        takes = METHOD_OPTIONS[self.method]
        for name in self.given():
            if name not in takes and name != "keep":
                raise ValueError(f"{where}option '{name}' does not apply to method "
                                 f"{self.method!r} (it takes {', '.join(takes)})")
        for name in METHOD_REQUIRES.get(self.method, ()):
            if getattr(self, name) is None:
                raise ValueError(f"{where}method {self.method!r} needs option '{name}'")
        for name in ("rtol", "atol", "dt", "ratio"):
            v = getattr(self, name)
            if v is not None and not (isinstance(v, (int, float)) and not isinstance(v, bool)
                                      and math.isfinite(v) and v > 0):
                raise ValueError(f"{where}option '{name}' must be a positive number, got {v!r}")
        if self.grid is not None and self.grid not in ("uniform", "geometric"):
            raise ValueError(f"{where}option 'grid' must be 'uniform' or 'geometric', "
                             f"got {self.grid!r}")
        if not (self.keep is None or isinstance(self.keep, Keep) or self.keep in KEEP_CHOICES):
            raise ValueError(f"{where}option 'keep' must be {', '.join(KEEP_CHOICES)} or a "
                             f"kelvinnet.Keep, got {self.keep!r}")

    def solve_kwargs(self, default_rtol: float) -> dict[str, Any]:
        """Keyword arguments of :func:`kelvinnet.solve`."""
        kw: dict[str, Any] = {"method": self.method, **self.given()}
        if "rtol" in METHOD_OPTIONS[self.method]:
            kw.setdefault("rtol", default_rtol)
        return kw


@dataclass(frozen=True)
class PulseTriangle(Load):
    """Tension-only triangle wave: from 0 up to ``peak = slope * period / 2`` at half a
    period, back down to 0 at ``period``, repeated.

    A zero-mean triangle puts a green-strain lattice in compression, where a tall
    lattice buckles at forces of a few hundredths per node; pulled only, it can be run
    at periods long enough to dissipate.
    """

    slope: float
    period: float

    def __post_init__(self):
        for name in ("slope", "period"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and not isinstance(v, bool)
                    and math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be a positive number, got {v!r}")

    @property
    def amplitude(self) -> float:  # the peak value
        return self.slope * self.period / 2

    def _pieces(self, t_end):
        half, out, k = self.period / 2, [], 0
        while k * half < t_end:
            t0 = k * half
            up = k % 2 == 0
            out.append((t0, *_affine(t0, 0.0 if up else self.amplitude,
                                     self.slope if up else -self.slope)))
            k += 1
        return out


@dataclass(frozen=True)
class Params:
    """Options of the built-in scenes (every field has a command-line flag).

    Parameters
    ----------
    size : int
        Lattice side ``n`` (an ``n x n`` lattice); the paper uses 20.
    reading : {"3^n", "3n"}
        Reading of the paper's ``tau_n = 3n`` (see ``Prony.paper``).
    strain : str, optional
        Link strain; default per scene (linear for creep and moduli, green for
        hysteresis and the strain map, as in the paper).
    energy : str
        Elastic law name.
    control : {"force", "displacement"}, optional
        Moduli: drive of the *device* (default displacement; the lattice is always also
        run under force).  Creep: force (default, creep and recovery) or displacement
        (the top row held at a prescribed displacement: relaxation and its recovery).
    method : str
        Solver name for :func:`kelvinnet.solve`.
    rtol : float, optional
        Solver tolerance (adaptive methods); default 1e-10 for moduli, 1e-8 otherwise.
    dt, grid : optional
        Step and grid of the fixed-step methods (``volterra`` needs ``dt``).
    amplitude : float, optional
        Creep only: force per loaded node; the default gives the paper's 6e-4
        instantaneous deformation.
    period : float
        Hysteresis period (s) of the tension-only triangle (:class:`PulseTriangle`,
        slope 1/(2 pi)); its peak is ``slope * period / 2``.
    cycles : int
        Hysteresis cycles.
    omegas : tuple of float, optional
        Moduli angular frequencies (rad/s); default a log sweep over 1e-4 ... 1e1
        and the paper's 0-6 Hz.
    lattice_points : int
        How many of the log-sweep frequencies the lattice is run at.
    quick : bool
        Fewer frequencies and output samples (tests, smoke runs).
    keep : str or Keep, optional
        Creep and hysteresis: ``keep=`` of :func:`kelvinnet.solve` (default every
        field); their tables and figures need only the response.
    """

    size: int = 20
    reading: str = "3^n"
    strain: str | None = None
    energy: str = "quadratic"
    control: str | None = None
    method: str = "ida"
    rtol: float | None = None
    dt: float | None = None
    grid: str | None = None
    amplitude: float | None = None
    period: float = 20.0
    cycles: int = 3
    omegas: tuple[float, ...] | None = None
    lattice_points: int = 6
    quick: bool = False
    keep: Any = None

    def __post_init__(self) -> None:
        if isinstance(self.size, bool) or not isinstance(self.size, int) or self.size < 2:
            raise ValueError(f"size must be an integer >= 2, got {self.size!r}")
        if isinstance(self.cycles, bool) or not isinstance(self.cycles, int) or self.cycles < 1:
            raise ValueError(f"cycles must be an integer >= 1, got {self.cycles!r}")
        if not (isinstance(self.period, (int, float)) and self.period > 0):
            raise ValueError(f"period must be positive, got {self.period!r}")
        self.solver().check()
        if self.omegas is not None:
            om = np.asarray(self.omegas, dtype=float)
            if om.ndim != 1 or om.size == 0 or np.any(~np.isfinite(om)) or np.any(om <= 0):
                raise ValueError(f"omegas must be positive numbers, got {self.omegas!r}")
        if self.control not in (None, "force", "displacement"):
            raise ValueError(f"unknown control {self.control!r}; choose 'force' or 'displacement'")
        paper_spectrum(self.reading)  # validates the reading

    def spectrum(self) -> Prony:
        return paper_spectrum(self.reading)

    def solver(self) -> SolverOptions:
        return SolverOptions(self.method, rtol=self.rtol, dt=self.dt, grid=self.grid,
                             keep=self.keep)


@dataclass
class SceneResult:
    """What a scene run produced.

    Attributes
    ----------
    name : str
    tables : dict
        ``name -> (column names, 2-D array)``, one CSV each.
    numbers : dict
        Scalars and short lists for the JSON summary and the report.
    data : dict
        Arrays the figure needs that are not tables (fields, geometry).
    notes : list of str
        Choices made where the paper is silent.
    """

    name: str
    tables: dict[str, tuple[list[str], np.ndarray]] = field(default_factory=dict)
    numbers: dict[str, Any] = field(default_factory=dict)
    data: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)


def paper_spectrum(reading: str = "3^n") -> Prony:
    """The paper's spectrum under ``reading`` (``"3^n"`` or ``"3n"``)."""
    return Prony.paper(reading)


def _lattice(nx: int, ny: int) -> Network:
    """``lattice(nx, ny)``, refused before it is built when even its smallest solve
    cannot fit in the machine's available memory (InsufficientMemory, a ValueError)."""
    from ..assembly.estimate import check_bytes, lattice_lower_bound
    check_bytes(lattice_lower_bound(nx, ny), f"a {nx} x {ny} lattice",
                "use a smaller lattice (--size or nx, ny)")
    return lattice(nx, ny)


def build_network(spec: dict[str, Any] | tuple) -> Network:
    """A network from a picklable description: ``("device",)``, ``("chain", n)`` or
    ``("lattice", nx, ny)``."""
    kind, *args = spec
    if kind == "device":
        return device()
    if kind == "chain":
        return chain(*args)
    if kind == "lattice":
        return _lattice(*args)
    raise ValueError(f"unknown network type {kind!r}; choose device, chain or lattice")


def static_compliance(net: Network, modulus: float = 1.0) -> float:
    """Mean loaded-node displacement per unit force per node of the purely elastic
    (instantaneous, linear-strain) network, ``c = w^T K^-1 f``."""
    elastic = Prony(np.zeros(0), gamma0=1.0, modulus=modulus)
    scene = Scene(net, elastic, Step(1.0), strain="linear", t_end=1.0)
    return float(solve(scene, t_eval=[0.0]).response[0])


# -- moduli -------------------------------------------------------------------------
@dataclass(frozen=True)
class ModulusTask:
    """One frequency of a moduli sweep (picklable: it crosses process boundaries)."""

    omega: float
    network: tuple
    spec: Prony
    control: str = "displacement"
    method: str = "ida"
    rtol: float = 1e-10
    periods: float = 4.0
    samples_per_period: int = 100


def run_modulus_task(task: ModulusTask) -> analysis.ModulusResult:
    """Build the Cosine scene of ``task``, solve it and extract ``E*``."""
    t_end = task.periods * 2 * math.pi / task.omega
    scene = Scene(build_network(task.network), task.spec, Cosine(1.0, task.omega),
                  strain="linear", control=task.control, t_end=t_end)
    return analysis.measure_modulus(scene, method=task.method, rtol=task.rtol,
                                    samples_per_period=task.samples_per_period)


def default_omegas(quick: bool) -> tuple[np.ndarray, np.ndarray]:
    """``(log sweep, paper's 0-6 Hz)`` angular frequencies (rad/s)."""
    log = np.logspace(-4, 1, 6 if quick else 16)
    hz = np.linspace(0.5, 6.0, 3 if quick else 12)
    return log, 2 * math.pi * hz


def run_moduli(p: Params, workers: int | None = 2, client=None, progress: bool = False) -> SceneResult:
    """Storage and loss moduli from time-domain runs of the device and the lattice.

    The device is driven by ``cos(omega t)`` under ``p.control``; the ``size x size``
    linear-strain lattice by a force ``cos(omega t)`` per top node.  Each run is fitted
    with the harmonic-plus-known-transients model (:mod:`kelvinnet.analysis`).
    """
    spec = p.spectrum()
    rtol = p.rtol or 1e-10
    if "rtol" not in METHOD_OPTIONS[p.method]:
        raise ValueError(f"moduli runs need an adaptive method (ida or reduced), not "
                         f"{p.method!r}: the harmonic fit is tied to rtol")
    if p.omegas is not None:
        log_w, hz_w = np.sort(np.asarray(p.omegas, dtype=float)), np.zeros(0)
    else:
        log_w, hz_w = default_omegas(p.quick)
    omegas = np.concatenate([log_w, hz_w])
    n_lat = min(p.lattice_points if not p.quick else 3, log_w.size)
    lat_w = log_w[np.unique(np.linspace(0, log_w.size - 1, n_lat).round().astype(int))]
    net = ("lattice", p.size, p.size)
    control = p.control or "displacement"
    tasks = [ModulusTask(float(w), ("device",), spec, control, p.method, rtol) for w in omegas]
    tasks += [ModulusTask(float(w), net, spec, "force", p.method, rtol) for w in lat_w]
    results = sweep(run_modulus_task, tasks, workers=workers, client=client,
                    progress=progress, desc="moduli")
    dev, lat = results[: omegas.size], results[omegas.size:]
    Ep, Epp = spec.storage(omegas), spec.loss(omegas)
    dEp = np.array([r.storage for r in dev])
    dEpp = np.array([r.loss for r in dev])
    err_p, err_pp = np.abs(dEp / Ep - 1), np.abs(dEpp / Epp - 1)
    c = static_compliance(build_network(net), spec.modulus)
    lEp = np.array([r.storage for r in lat])
    lEpp = np.array([r.loss for r in lat])
    tan_dev = spec.loss(lat_w) / spec.storage(lat_w)
    tan_err = np.abs((lEpp / lEp) / tan_dev - 1)
    # A shared spectrum makes the lattice's E* = E*_device / (K~ c): scale it back.
    scaled_err = np.abs(np.concatenate([lEp * c * spec.modulus / spec.storage(lat_w),
                                        lEpp * c * spec.modulus / spec.loss(lat_w)]) - 1)
    res = SceneResult("moduli")
    res.tables["moduli_device"] = (
        ["omega", "f", "E_storage_exact", "E_loss_exact", "E_storage_run",
         "E_loss_run", "rel_err_storage", "rel_err_loss", "fit_residual", "steps"],
        np.column_stack([omegas, omegas / (2 * math.pi), Ep, Epp, dEp, dEpp, err_p, err_pp,
                         [r.fit_residual for r in dev], [r.steps for r in dev]]))
    res.tables["moduli_lattice"] = (
        ["omega", "E_storage_run", "E_loss_run", "tan_delta_run", "tan_delta_device",
         "rel_err_tan_delta", "E_storage_scaled", "E_loss_scaled", "steps"],
        np.column_stack([lat_w, lEp, lEpp, lEpp / lEp, tan_dev, tan_err,
                         lEp * c * spec.modulus, lEpp * c * spec.modulus,
                         [r.steps for r in lat]]))
    in_range = (omegas >= 1e-4 * (1 - 1e-12)) & (omegas <= 1e1 * (1 + 1e-12))
    res.numbers.update({
        "device_control": control, "rtol": rtol, "lattice": f"{p.size}x{p.size}",
        "omega_min": float(omegas.min()), "omega_max": float(omegas.max()),
        "max_rel_err_storage": float(err_p.max()), "max_rel_err_loss": float(err_pp.max()),
        "max_rel_err_1e-4_to_1e1": float(max(err_p[in_range].max(initial=0.0),
                                             err_pp[in_range].max(initial=0.0))),
        "lattice_static_compliance": c,
        "lattice_max_rel_err_tan_delta": float(tan_err.max()),
        "lattice_max_rel_err_scaled_modulus": float(scaled_err.max()),
        "runs": len(tasks),
    })
    # How flat E'' is between the spectrum's outer rates (exact formula, dense grid).
    band = np.geomspace(1 / spec.taus.max(), 1 / spec.taus.min(), 2001)
    loss_band = spec.loss(band)
    res.numbers.update({
        "loss_band_rad_s": [float(band[0]), float(band[-1])],
        "loss_band_min": float(loss_band.min()), "loss_band_max": float(loss_band.max()),
        "loss_band_half_spread": float((loss_band.max() - loss_band.min())
                                       / (loss_band.max() + loss_band.min())),
    })
    res.data["spectrum"] = spec
    res.notes.append(
        "Moduli are extracted from time-domain runs of 4 periods from rest by a least-squares "
        "fit of cos, sin and the known transient exponentials (relaxation rates 1/tau_n under "
        "displacement control, retardation rates under force control); no steady state is "
        "waited for.")
    res.notes.append(
        f"The lattice is driven by a force cos(omega t) per top node; its structural modulus "
        f"(force per node over mean top displacement) times its static compliance "
        f"c = {c:.6g} is compared with the device's E'.")
    return res


# -- creep ----------------------------------------------------------------------------
def run_creep(p: Params, t_on: float = 0.0, t_off: float = 40.0, t_end: float = 80.0,
              n_out: int | None = None) -> SceneResult:
    """Creep and recovery of the ``size x size`` lattice: load on for ``[t_on, t_off)``.

    Under force control (the default) the force per top node defaults to the one whose
    instantaneous (elastic) mean top displacement is the paper's 6e-4, from the
    lattice's static compliance.  Under displacement control the top row is held at a
    prescribed displacement (default 6e-4) and the response is the total reaction: a
    relaxation test, with its exact reference ``R = u k g(t)`` (``k`` the static
    stiffness, ``g = G / K~``).
    """
    if p.control == "displacement":
        return _run_relaxation(p, t_on, t_off, t_end, n_out)
    spec = p.spectrum()
    strain = p.strain or "linear"
    net = _lattice(p.size, p.size)
    c = static_compliance(net, spec.modulus)
    amp = p.amplitude if p.amplitude is not None else PAPER_CREEP_JUMP / c
    scene = Scene(net, spec, OnOff(amp, t_on, t_off), strain=strain, energy=p.energy,
                  t_end=t_end)
    n = n_out or (161 if p.quick else 801)
    t = np.linspace(0.0, t_end, n)
    sol = solve(scene, t_eval=t, **p.solver().solve_kwargs(1e-8))
    res = SceneResult("creep")
    cols = [t, sol.load, sol.response]
    names = ["t", "load", "response"]
    exactable = strain == "linear" and scene.energy.name == "quadratic"
    if exactable:
        # Linear network with one shared spectrum: u = c K~ (J * dF) (see analysis).
        J = spec.creep_compliance
        on = (t >= t_on) * J(np.maximum(t - t_on, 0.0))
        off = (t >= t_off) * J(np.maximum(t - t_off, 0.0))
        exact = amp * c * spec.modulus * (on - off)
        cols.append(exact)
        names.append("exact")
        err = float(np.max(np.abs(sol.response - exact)) / np.max(np.abs(exact)))
        res.numbers["max_rel_err_vs_exact"] = err
    i_off = int(np.searchsorted(t, t_off))
    res.tables["creep"] = (names, np.column_stack(cols))
    res.numbers.update({
        "control": "force",
        "lattice": f"{p.size}x{p.size}", "strain": strain, "force_per_node": amp,
        "static_compliance": c, "instantaneous_deformation": float(sol.response[0]),
        "deformation_before_unload": float(sol.response[i_off - 1]),
        "deformation_after_unload": float(sol.response[i_off]),
        "final_deformation": float(sol.response[-1]), "method": sol.method,
        "steps": sol.stats.steps,
        "wall_time_s": sol.stats.wall_time,
    })
    res.data.update(t_on=t_on, t_off=t_off, solution=sol, network=net)
    if p.amplitude is None:
        res.notes.append(
            f"Force per top node F = 6e-4 / c = {amp:.6g}, with c = {c:.6g} the static "
            f"compliance of the {p.size}x{p.size} lattice (mean top displacement per unit "
            f"force per node), so the instantaneous deformation is the paper's 6e-4.")
    return res


def static_stiffness(net: Network, modulus: float = 1.0) -> float:
    """Total reaction on the loaded nodes per unit prescribed displacement of them all,
    of the purely elastic (instantaneous, linear-strain) network."""
    elastic = Prony(np.zeros(0), gamma0=1.0, modulus=modulus)
    scene = Scene(net, elastic, Step(1.0), strain="linear", control="displacement",
                  t_end=1.0)
    return float(solve(scene, t_eval=[0.0]).response[0])


def _run_relaxation(p: Params, t_on: float, t_off: float, t_end: float,
                    n_out: int | None) -> SceneResult:
    spec = p.spectrum()
    strain = p.strain or "linear"
    net = _lattice(p.size, p.size)
    k = static_stiffness(net, spec.modulus)
    amp = p.amplitude if p.amplitude is not None else PAPER_CREEP_JUMP
    scene = Scene(net, spec, OnOff(amp, t_on, t_off), strain=strain, energy=p.energy,
                  control="displacement", t_end=t_end)
    t = np.linspace(0.0, t_end, n_out or (161 if p.quick else 801))
    sol = solve(scene, t_eval=t, **p.solver().solve_kwargs(1e-8))
    res = SceneResult("creep")
    cols = [t, sol.load, sol.response]
    names = ["t", "load", "response"]
    if strain == "linear" and scene.energy.name == "quadratic":
        # Linear network, one shared spectrum: R = u k [g(t - t_on) - g(t - t_off)].
        g = lambda s: spec.relaxation(s) / spec.modulus  # noqa: E731
        exact = amp * k * ((t >= t_on) * g(np.maximum(t - t_on, 0.0))
                           - (t >= t_off) * g(np.maximum(t - t_off, 0.0)))
        cols.append(exact)
        names.append("exact")
        res.numbers["max_rel_err_vs_exact"] = float(np.max(np.abs(sol.response - exact))
                                                    / np.max(np.abs(exact)))
    i_off = int(np.searchsorted(t, t_off))
    res.tables["creep"] = (names, np.column_stack(cols))
    res.numbers.update({
        "control": "displacement", "lattice": f"{p.size}x{p.size}", "strain": strain,
        "displacement": amp, "static_stiffness": k,
        "instantaneous_reaction": float(sol.response[0]),
        "reaction_before_unload": float(sol.response[i_off - 1]),
        "reaction_after_unload": float(sol.response[i_off]),
        "final_reaction": float(sol.response[-1]), "method": sol.method,
        "steps": sol.stats.steps,
        "wall_time_s": sol.stats.wall_time,
    })
    res.data.update(t_on=t_on, t_off=t_off, solution=sol, network=net)
    res.notes.append(
        f"Displacement control: every top node held at {amp:.6g} along +y for "
        f"{t_on:g} <= t < {t_off:g} s, then at 0 (a relaxation test and its recovery); the "
        f"response is the total reaction on the top row, k = {k:.6g} its static stiffness.")
    return res


# -- hysteresis and strain map -----------------------------------------------------------
def _hysteresis_solution(p: Params):
    spec = p.spectrum()
    strain = p.strain or "green"
    net = _lattice(p.size, p.size)
    load = PulseTriangle(PAPER_SLOPE, float(p.period))
    t_end = p.cycles * float(p.period)
    per_cycle = 160 if p.quick else 400  # even: every kink (half periods) is an output time
    t = np.linspace(0.0, t_end, p.cycles * per_cycle + 1)
    scene = Scene(net, spec, load, strain=strain, energy=p.energy, t_end=t_end)
    return scene, solve(scene, t_eval=t, **p.solver().solve_kwargs(1e-8))


def run_hysteresis(p: Params) -> SceneResult:
    """Tension-only triangle force (slope 1/(2 pi)) on the lattice, ``cycles`` cycles.

    Per cycle: the work of the top forces ``n_top * int F d(mean u)`` and the area of the
    sampled loop; the force is 0 at both ends of a cycle, so the two agree even while
    the loop drifts (the closing chord carries no force).
    """
    scene, sol = _hysteresis_solution(p)
    res = SceneResult("hysteresis")
    _hysteresis_numbers(res, scene, sol, p)
    return res


def _hysteresis_numbers(res: SceneResult, scene: Scene, sol, p: Params) -> None:
    n_top = scene.net.loaded.size
    period = float(p.period)
    energy, area, drift = [], [], []
    for k in range(p.cycles):
        idx = analysis.last_cycle(sol.t, period, cycle=k)
        energy.append(n_top * analysis.cycle_energy(sol.t[idx], sol.response[idx], scene.load))
        area.append(n_top * analysis.loop_area(sol.response[idx], sol.load[idx]))
        drift.append(float(sol.response[idx[-1]] - sol.response[idx[0]]))
    energy, area = np.array(energy), np.array(area)
    spec = scene.spec
    omega = 2 * math.pi / period
    res.tables["hysteresis"] = (["t", "load", "response"],
                                np.column_stack([sol.t, sol.load, sol.response]))
    res.tables["hysteresis_cycles"] = (
        ["cycle", "work_per_cycle", "loop_area", "rel_diff", "drift"],
        np.column_stack([np.arange(1, p.cycles + 1), energy, area, np.abs(area / energy - 1),
                         drift]))
    res.numbers.update({
        "lattice": f"{p.size}x{p.size}", "strain": scene.strain, "slope": PAPER_SLOPE,
        "period_s": period, "peak_force_per_node": scene.load.amplitude, "cycles": p.cycles,
        "n_top": int(n_top), "energy_per_cycle": energy.tolist(), "loop_area": area.tolist(),
        "drift_per_cycle": drift,
        "max_rel_diff_energy_vs_area": float(np.max(np.abs(area / energy - 1))),
        "tan_delta_at_2pi_over_period": float(spec.loss(omega) / spec.storage(omega)),
        "steps": sol.stats.steps, "wall_time_s": sol.stats.wall_time,
    })
    res.data.update(solution=sol, network=scene.net)
    res.notes.append(
        f"Hysteresis load: a tension-only triangle (0 up to {scene.load.amplitude:.4g} per top "
        f"node at half the period, back to 0), slope 1/(2 pi) as in the paper, period "
        f"{period:g} s (the paper gives only the slope). A zero-mean triangle compresses a "
        "green-strain 20x20 lattice, which buckles at about 0.05-0.08 per node, so it could "
        "only run at periods near 1 s, where the spectrum's loss tangent is about 0.01 and "
        "the loop is a line.")
    res.notes.append(
        "Energy per cycle = n_top * int F d(mean u) over the cycle, from [F u] - int u F' dt "
        "with the exact load rate (Simpson per linear piece); loop area = shoelace area of "
        "the sampled (u, F) polygon. F = 0 at both ends of every cycle, so they agree to "
        "O(h^2) even though the loop drifts (creep under the mean force); the work equals "
        "the energy dissipated only once the loop has stopped drifting.")


def run_strainmap(p: Params) -> SceneResult:
    """Link strain over the lattice at the last peak of the hysteresis run."""
    scene, sol = _hysteresis_solution(p)
    res = SceneResult("strainmap")
    t_peak = (p.cycles - 1) * float(p.period) + float(p.period) / 2
    k = int(np.argmin(np.abs(sol.t - t_peak)))
    net = scene.net
    X = net.positions
    U = sol.displacement[k]
    res.tables["strainmap"] = (
        ["link", "a", "b", "xa", "ya", "xb", "yb", "strain", "stress"],
        np.column_stack([np.arange(net.n_links), net.links, (X + U)[net.links[:, 0]],
                         (X + U)[net.links[:, 1]], sol.strain[k], sol.stress[k]]))
    res.numbers.update({
        "lattice": f"{p.size}x{p.size}", "strain": scene.strain, "t_s": float(sol.t[k]),
        "force_per_node": float(sol.load[k]), "strain_min": float(sol.strain[k].min()),
        "strain_max": float(sol.strain[k].max()),
    })
    res.data.update(positions=X, links=net.links, displacement=U, strain=sol.strain[k],
                    stress=sol.stress[k], t=float(sol.t[k]))
    res.notes.append(f"Strain map at t = {sol.t[k]:g} s, the peak tension of the last "
                     "hysteresis cycle, on the deformed lattice (true scale).")
    # The same run serves the hysteresis loop (the paper's Figure 3 left).
    _hysteresis_numbers(res, scene, sol, p)
    return res


RUNNERS: dict[str, Callable[..., SceneResult]] = {
    "creep": run_creep, "moduli": run_moduli, "hysteresis": run_hysteresis,
    "strainmap": run_strainmap,
}


def run_scene(name: str, p: Params, workers: int | None = 2, client=None,
              progress: bool = False) -> SceneResult:
    """Run the built-in scene ``name`` with options ``p``."""
    if name not in RUNNERS:
        raise ValueError(f"unknown scene {name!r}; choose one of {', '.join(SCENES)} "
                         "or a .toml file")
    if name == "moduli":
        return run_moduli(p, workers=workers, client=client, progress=progress)
    return RUNNERS[name](p)


# -- TOML --------------------------------------------------------------------------------
_PARAM_TYPES: dict[str, tuple[type, ...]] = {
    "size": (int,), "reading": (str,), "strain": (str,), "energy": (str,),
    "control": (str,), "method": (str,), "rtol": (int, float), "dt": (int, float),
    "grid": (str,), "amplitude": (int, float), "period": (int, float), "cycles": (int,),
    "omegas": (list,), "lattice_points": (int,), "quick": (bool,), "keep": (str, dict),
}

_SELECTOR = (list, str, dict)
_NETWORK_KEYS: dict[str, dict[str, tuple[type, ...]]] = {
    "device": {}, "chain": {"n": (int,)}, "lattice": {"nx": (int,), "ny": (int,)},
    "mesh": {"path": (str,), "fixed": _SELECTOR, "loaded": _SELECTOR, "direction": (list,),
             "fixed_axes": (list,), "dim": (int,)},
    "table": {"nodes": (str,), "links": (str,), "fixed": _SELECTOR, "loaded": _SELECTOR,
              "direction": (list,), "fixed_axes": (list,)},
}
_NETWORK_REQUIRED = {"chain": ("n",), "lattice": ("nx", "ny"),
                     "mesh": ("path", "fixed", "loaded"),
                     "table": ("nodes", "links", "fixed", "loaded")}
_SPECTRUM_KEYS = {"reading": (str,), "taus": (list,), "gamma0": (int, float),
                  "gammas": (list,), "modulus": (int, float), "prony_csv": (str,),
                  "fit": (dict,)}
_LOAD_KEYS = {"type": (str,), "amplitude": (int, float), "t_on": (int, float),
              "t_off": (int, float), "omega": (int, float), "slope": (int, float),
              "period": (int, float), "csv": (str,), "kind": (str,), "t_column": (str,),
              "f_column": (str,)}
#: A tabulated load (``type = "table"``) reads its samples from a CSV file.
_TABLE_LOAD_KEYS = ("csv", "kind", "t_column", "f_column")
_SOLVER_KEYS = {"method": (str,), "rtol": (int, float), "atol": (int, float),
                "dt": (int, float), "grid": (str,), "ratio": (int, float),
                "linsolver": (str,), "integrator": (str,), "keep": (str, dict)}
_OUTPUT_KEYS = {"spacing": (str,), "n": (int,), "t_first": (int, float), "times": (list,)}
_CUSTOM_TABLES = ("network", "spectrum", "load", "load_group", "solver", "output")
#: Keys of one ``[[material]]``: which links, a spectrum (as in [spectrum], whose
#: ``modulus`` is the material's), and the law.
_MATERIAL_KEYS = {"links": (list, str, dict), "modulus": (int, float), "energy": (str,),
                  "b": (int, float),
                  **{k: v for k, v in _SPECTRUM_KEYS.items() if k != "modulus"}}
#: One ``[[load_group]]`` table: nodes (a selector), direction or vectors, control, and
#: the history as a ``[load_group.history]`` table with the keys of ``[load]``.
_GROUP_KEYS = {"nodes": _SELECTOR, "direction": (list,), "vectors": (list,),
               "control": (str,), "history": (dict,)}
_CUSTOM_KEYS = {"scene": (str,), "strain": (str,), "energy": (str,), "control": (str,),
                "t_end": (int, float), "method": (str,), "rtol": (int, float),
                "n_out": (int,), "mass": (int, float, list), "damping": (int, float, list)}


@dataclass(frozen=True)
class CustomScene:
    """A scene fully described in a TOML file (``scene = "custom"``).

    Attributes
    ----------
    scene : Scene
    solver : SolverOptions
    t_eval : ndarray
        Output times.
    output : str
        How the output times were given (for the summary).
    source : str
        The file.
    solver_keys : frozenset of str
        The solver options the file gave (``method`` included).
    """

    scene: Scene
    solver: SolverOptions
    t_eval: np.ndarray
    output: str
    source: str
    solver_keys: frozenset = frozenset()


@dataclass(frozen=True)
class SceneFile:
    """What a scene file holds: a built-in scene's :class:`Params` or a custom scene.

    ``keys`` are the options the file itself gives (so a summary can say where every
    value came from).
    """

    kind: str
    params: Params | None
    custom: CustomScene | None
    keys: frozenset
    path: Path


def _check_type(path: Path, key: str, value, types: tuple[type, ...]) -> None:
    ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
    if not ok:
        names = " or ".join(t.__name__ for t in types)
        raise SceneFileError(f"{path}: key '{key}' must be {names}, got {value!r}")


def _check_keys(path: Path, table: dict, prefix: str, known: dict, what: str = "") -> None:
    for key, value in table.items():
        if key not in known:
            raise SceneFileError(f"{path}: unknown key '{prefix}{key}'{what}; known: "
                                 f"{', '.join(sorted(known)) or 'none'}")
        _check_type(path, prefix + key, value, known[key])


def _load_toml(path: Path) -> dict:
    try:
        with path.open("rb") as f:
            return tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise SceneFileError(f"{path}: not valid TOML: {exc}") from None
    except UnicodeDecodeError:
        raise SceneFileError(f"{path}: not a text file (not UTF-8): not a TOML scene "
                             "file") from None
    except OSError as exc:
        raise SceneFileError(f"{path}: cannot read: {exc.strerror or exc}") from None


def read_scene_file(path: str | Path) -> SceneFile:
    """Read a scene file (the keys are documented in ``docs/cli.md``).

    ``scene = "<creep|moduli|hysteresis|strainmap>"`` with any :class:`Params` field as a
    top-level key runs a built-in scene; ``scene = "custom"`` with tables ``[network]``,
    ``[spectrum]``, ``[load]`` and optionally ``[solver]`` and ``[output]`` describes
    any scene.  Paths inside the file are relative to the file's folder.

    Raises
    ------
    SceneFileError
        Unreadable or malformed file, unknown, mistyped or inapplicable key; the
        message names the file and the key.
    """
    path = Path(path)
    doc = _load_toml(path)
    if "scene" not in doc:
        raise SceneFileError(f"{path}: missing key 'scene' (one of {', '.join(SCENES)}, custom)")
    name = doc["scene"]
    _check_type(path, "scene", name, (str,))
    if name == "custom":
        custom = _read_custom(path, doc)
        return SceneFile(name, None, custom, custom.solver_keys, path)
    if name not in SCENES:
        raise SceneFileError(f"{path}: key 'scene': unknown scene {name!r}; choose one of "
                             f"{', '.join(SCENES)}, custom")
    kwargs = {k: v for k, v in doc.items() if k != "scene"}
    _check_keys(path, kwargs, "", _PARAM_TYPES, f" for scene {name!r}")
    for key in kwargs:
        if key not in SCENE_OPTIONS[name]:
            raise SceneFileError(f"{path}: key '{key}' does not apply to scene {name!r} "
                                 f"(it takes {', '.join(sorted(SCENE_OPTIONS[name]))})")
    if "omegas" in kwargs:
        kwargs["omegas"] = tuple(kwargs["omegas"])
    try:
        if "keep" in kwargs:
            kwargs["keep"] = parse_keep(kwargs["keep"], "key 'keep'")
        params = Params(**kwargs)
    except ValueError as exc:
        raise SceneFileError(f"{path}: {exc}") from None
    return SceneFile(name, params, None, frozenset(kwargs), path)


def _table(path: Path, doc: dict, name: str, required: bool = True) -> dict:
    if name not in doc:
        if required:
            raise SceneFileError(f"{path}: missing table [{name}]")
        return {}
    table = doc[name]
    if not isinstance(table, dict):
        raise SceneFileError(f"{path}: key '{name}' must be a table")
    return table


def _require(path: Path, table: dict, prefix: str, key: str):
    if key not in table:
        raise SceneFileError(f"{path}: missing key '{prefix}.{key}'")
    return table[key]


def _file(path: Path, rel: str, key: str) -> Path:
    """A path given in the scene file, relative to the file's folder; it must exist."""
    p = Path(rel)
    if not p.is_absolute():
        p = path.parent / p
    if not p.is_file():
        raise SceneFileError(f"{path}: key '{key}': no such file {p}")
    return p


def _selector(path: Path, key: str, value):
    """A node selector of a mesh network: indices, a tag name, a box or a plane."""
    if isinstance(value, str):
        return value
    if isinstance(value, list):
        if not all(isinstance(v, int) and not isinstance(v, bool) for v in value):
            raise SceneFileError(f"{path}: key '{key}' as a list must hold node indices "
                                 f"(integers), got {value!r}")
        return np.asarray(value, dtype=np.int64)
    keys = set(value)
    if keys <= {"box_min", "box_max"} and keys:
        lo = np.asarray(value.get("box_min", []), dtype=float)
        hi = np.asarray(value.get("box_max", []), dtype=float)
        if "box_min" not in value or "box_max" not in value or lo.shape != hi.shape \
                or lo.ndim != 1 or np.any(lo > hi):
            raise SceneFileError(f"{path}: key '{key}': a box needs box_min and box_max of "
                                 f"equal length with box_min <= box_max, got {value!r}")
        return lambda X, lo=lo, hi=hi: np.all((X >= lo) & (X <= hi), axis=1)
    if keys <= {"axis", "value", "tol"} and {"axis", "value"} <= keys:
        axis, at, tol = value["axis"], value["value"], value.get("tol", 1e-9)
        axes = {"x": 0, "y": 1, "z": 2}
        if axis not in axes or not isinstance(at, (int, float)) or isinstance(at, bool) \
                or not isinstance(tol, (int, float)) or tol < 0:
            raise SceneFileError(f"{path}: key '{key}': a plane is axis = \"x\"|\"y\"|\"z\", "
                                 f"value = number, optional tol >= 0; got {value!r}")
        i = axes[axis]
        return lambda X, i=i, at=float(at), tol=float(tol): np.abs(X[:, i] - at) <= tol
    raise SceneFileError(f"{path}: key '{key}': a selector is a list of node indices, a "
                         "mesh tag name, {box_min = [...], box_max = [...]} or {axis = "
                         f"\"y\", value = 0.0}}; got {value!r}")


def _network(path: Path, net_t: dict) -> Network:
    kind = _require(path, net_t, "network", "type")
    _check_type(path, "network.type", kind, (str,))
    if kind not in _NETWORK_KEYS:
        raise SceneFileError(f"{path}: key 'network.type': unknown network {kind!r}; "
                             f"choose {', '.join(_NETWORK_KEYS)}")
    rest = {k: v for k, v in net_t.items() if k != "type"}
    _check_keys(path, rest, "network.", _NETWORK_KEYS[kind], f" for a {kind} network")
    for key in _NETWORK_REQUIRED.get(kind, ()):
        _require(path, net_t, "network", key)
    if kind == "device":
        return device()
    if kind == "chain":
        return chain(net_t["n"])
    if kind == "lattice":
        return _lattice(net_t["nx"], net_t["ny"])
    kwargs = {k: _selector(path, f"network.{k}", net_t[k]) for k in ("fixed", "loaded")}
    if "direction" in net_t:
        kwargs["direction"] = np.asarray(net_t["direction"], dtype=float)
    for key in ("fixed_axes", "dim"):
        if key in net_t:
            kwargs[key] = net_t[key]
    if kind == "table":
        nodes = _file(path, net_t["nodes"], "network.nodes")
        links = _file(path, net_t["links"], "network.links")
        return Network.from_table(nodes, links, **kwargs)
    mesh = _file(path, net_t["path"], "network.path")
    return Network.from_mesh(mesh, **kwargs)


def _measured(path: Path, data: Path) -> dict[str, np.ndarray]:
    """Columns of a measured-data CSV: ``omega`` (rad/s) or ``f_hz``, ``storage``,
    ``loss``; or ``t``, ``relaxation``."""
    try:
        tab = np.genfromtxt(data, delimiter=",", names=True, comments="#", dtype=float,
                            encoding="utf-8")
    except (ValueError, UnicodeDecodeError) as exc:
        raise SceneFileError(f"{path}: key 'spectrum.fit.data': cannot read {data}: "
                             f"{exc}") from None
    cols = set(tab.dtype.names or ())
    if {"storage", "loss"} <= cols and cols & {"omega", "f_hz"}:
        omega = tab["omega"] if "omega" in cols else 2 * math.pi * tab["f_hz"]
        return {"omega": np.atleast_1d(omega), "storage": np.atleast_1d(tab["storage"]),
                "loss": np.atleast_1d(tab["loss"])}
    if {"t", "relaxation"} <= cols:
        return {"t": np.atleast_1d(tab["t"]), "relaxation": np.atleast_1d(tab["relaxation"])}
    raise SceneFileError(f"{path}: key 'spectrum.fit.data': {data} needs the columns "
                         f"omega (or f_hz), storage, loss; or t, relaxation; found "
                         f"{sorted(cols)}")


def _spectrum(path: Path, spec_t: dict, prefix: str = "spectrum") -> Prony:
    _check_keys(path, spec_t, f"{prefix}.", _SPECTRUM_KEYS)
    sources = [k for k in ("reading", "taus", "prony_csv", "fit") if k in spec_t]
    if len(sources) > 1:
        raise SceneFileError(f"{path}: [{prefix}] gives {' and '.join(sources)}: give one "
                             "of reading, taus, prony_csv, fit")
    source = sources[0] if sources else "reading"
    for key in ("gamma0", "gammas", "modulus"):
        if key in spec_t and source != "taus":
            raise SceneFileError(f"{path}: key '{prefix}.{key}' applies only with "
                                 f"{prefix}.taus")
    if source == "taus":
        return Prony(spec_t["taus"], gamma0=spec_t.get("gamma0", 0.25),
                     gammas=spec_t.get("gammas"), modulus=spec_t.get("modulus", 1.0))
    if source == "prony_csv":
        return Prony.read_csv(_file(path, spec_t["prony_csv"], f"{prefix}.prony_csv"))
    if source == "fit":
        fit = dict(spec_t["fit"])
        datafile = _file(path, _require(path, fit, "spectrum.fit", "data"), "spectrum.fit.data")
        data = _measured(path, datafile)
        del fit["data"]
        fit.setdefault("source", str(datafile))
        clash = sorted(set(fit) & set(data))
        if clash:
            raise SceneFileError(f"{path}: keys {['spectrum.fit.' + c for c in clash]} are "
                                 "columns of the data file, not options")
        try:
            return Prony.fit(**data, **fit)
        except TypeError as exc:
            raise SceneFileError(f"{path}: [spectrum.fit]: {exc}") from None
    return paper_spectrum(spec_t.get("reading", "3^n"))


def _link_selector(path: Path, key: str, value, net: Network) -> np.ndarray:
    """The links of a ``[[material]]``: link indices, or a box or plane selector applied
    to the links' midpoints."""
    if isinstance(value, str):
        raise SceneFileError(f"{path}: key '{key}': links are a list of link indices, a "
                             "box or plane over the link midpoints, or \"rest\"; got "
                             f"{value!r}")
    sel = _selector(path, key, value)
    if isinstance(sel, np.ndarray):
        return sel
    return sel(net.positions[net.links].mean(axis=1))


def _materials(path: Path, mats, net: Network) -> list:
    """``[(link_indices, Material), ...]`` from the ``[[material]]`` tables; at most one
    of them takes ``links = "rest"`` (every link no other one names)."""
    if not isinstance(mats, list) or not mats or not all(isinstance(m, dict) for m in mats):
        raise SceneFileError(f"{path}: 'material' must be an array of tables ([[material]])")
    pairs, rest = [], None
    for i, m in enumerate(mats):
        where = f"material[{i}]"
        _check_keys(path, m, f"{where}.", _MATERIAL_KEYS)
        links = _require(path, m, where, "links")
        spec = _spectrum(path, {k: v for k, v in m.items()
                                if k in _SPECTRUM_KEYS and k != "modulus"}, where)
        try:
            mat = Material(spec, m.get("modulus"), m.get("energy", "quadratic"), m.get("b"))
        except ValueError as exc:
            raise SceneFileError(f"{path}: [{where}]: {exc}") from None
        if links == "rest":
            if rest is not None:
                raise SceneFileError(f"{path}: key '{where}.links': \"rest\" is already "
                                     f"taken by material[{rest}]")
            rest = i
            pairs.append(mat)
            continue
        pairs.append((_link_selector(path, f"{where}.links", links, net), mat))
    if rest is not None:
        left = np.ones(net.n_links, dtype=bool)
        for i, pair in enumerate(pairs):
            if i != rest:
                left[pair[0]] = False
        if not left.any():
            raise SceneFileError(f"{path}: key 'material[{rest}].links': \"rest\" is empty "
                                 "(the other materials take every link)")
        pairs[rest] = (left, pairs[rest])
    return pairs


def _load(path: Path, load_t: dict, prefix: str = "load") -> Load:
    _check_keys(path, load_t, f"{prefix}.", _LOAD_KEYS)
    ltype = _require(path, load_t, prefix, "type")
    args = {k: v for k, v in load_t.items() if k != "type"}
    makers = {"step": Step, "onoff": OnOff, "cosine": Cosine, "triangle": Triangle,
              "pulse_triangle": PulseTriangle}
    if ltype == "table":
        for k in args:
            if k not in _TABLE_LOAD_KEYS:
                raise SceneFileError(f"{path}: key '{prefix}.{k}' does not apply to a table "
                                     f"load (takes {', '.join(sorted(_TABLE_LOAD_KEYS))})")
        data = _file(path, _require(path, load_t, prefix, "csv"), f"{prefix}.csv")
        # Table.read_csv's errors name the CSV file and its line.
        return Table.read_csv(data, **{k: v for k, v in args.items() if k != "csv"})
    if ltype not in makers:
        raise SceneFileError(f"{path}: key '{prefix}.type': unknown load {ltype!r}; choose "
                             f"{', '.join([*makers, 'table'])}")
    allowed = {f.name for f in fields(makers[ltype])}
    for k in args:
        if k not in allowed:
            raise SceneFileError(f"{path}: key '{prefix}.{k}' does not apply to a {ltype} "
                                 f"load (takes {', '.join(sorted(allowed))})")
    return makers[ltype](**args)


def _load_groups(path: Path, doc: dict) -> list[LoadGroup]:
    """The ``[[load_group]]`` tables of a custom scene (docs/cli.md)."""
    groups_t = doc["load_group"]
    if not isinstance(groups_t, list) or not groups_t \
            or not all(isinstance(g, dict) for g in groups_t):
        raise SceneFileError(f"{path}: 'load_group' must be one or more [[load_group]] tables")
    if "load" in doc:
        raise SceneFileError(f"{path}: give [load] or [[load_group]] tables, not both")
    if "control" in doc:
        raise SceneFileError(f"{path}: key 'control': with [[load_group]] each group has its "
                             "own control (load_group.control)")
    out = []
    for i, g in enumerate(groups_t):
        where = f"load_group[{i}]"
        _check_keys(path, g, f"{where}.", _GROUP_KEYS)
        nodes = _selector(path, f"{where}.nodes", _require(path, g, where, "nodes"))
        history = _load(path, _require(path, g, where, "history"), f"{where}.history")
        kwargs = {k: np.asarray(g[k], dtype=float) for k in ("direction", "vectors") if k in g}
        try:
            out.append(LoadGroup(nodes, history, control=g.get("control", "force"), **kwargs))
        except ValueError as exc:
            raise SceneFileError(f"{path}: [{where}]: {exc}") from None
    return out


def _solver(path: Path, doc: dict, solver_t: dict) -> tuple[SolverOptions, frozenset]:
    _check_keys(path, solver_t, "solver.", _SOLVER_KEYS)
    given = dict(solver_t)
    for key in ("method", "rtol"):
        if key in doc:
            if key in given:
                raise SceneFileError(f"{path}: '{key}' is given both at the top and in "
                                     "[solver]; give it once")
            given[key] = doc[key]
    if "keep" in given:
        try:
            given["keep"] = parse_keep(given["keep"], "key 'solver.keep'")
        except ValueError as exc:
            raise SceneFileError(f"{path}: [solver]: {exc}") from None
    opts = SolverOptions(**given)
    try:
        opts.check()
    except ValueError as exc:
        raise SceneFileError(f"{path}: [solver]: {exc}") from None
    return opts, frozenset(given)


def output_times(t_end: float, spacing: str = "uniform", n: int = 401,
                 t_first: float | None = None, times=None) -> np.ndarray:
    """Output times over ``[0, t_end]``: ``n`` uniform ones, ``n`` log-spaced ones
    (``0`` then ``t_first ... t_end`` geometrically), or the listed ``times``."""
    if times is not None:
        t = np.asarray(times, dtype=float)
        if t.ndim != 1 or t.size == 0 or np.any(~np.isfinite(t)) or np.any(np.diff(t) <= 0) \
                or t[0] < 0 or t[-1] > t_end:
            raise ValueError(f"times must be increasing numbers in [0, t_end={t_end:g}]")
        return t
    if isinstance(n, bool) or not isinstance(n, int) or n < 2:
        raise ValueError(f"n must be an integer >= 2, got {n!r}")
    if spacing == "uniform":
        if t_first is not None:
            raise ValueError("t_first applies only to spacing = 'log'")
        return np.linspace(0.0, t_end, n)
    if spacing == "log":
        if t_first is None:
            raise ValueError("spacing = 'log' needs t_first (the first positive output time)")
        if not (isinstance(t_first, (int, float)) and 0 < t_first < t_end):
            raise ValueError(f"t_first must lie in (0, t_end={t_end:g}), got {t_first!r}")
        return np.concatenate([[0.0], np.geomspace(float(t_first), t_end, n - 1)])
    raise ValueError(f"spacing must be 'uniform' or 'log', got {spacing!r}")


def _output(path: Path, doc: dict, out_t: dict, t_end: float) -> tuple[np.ndarray, str]:
    _check_keys(path, out_t, "output.", _OUTPUT_KEYS)
    given = dict(out_t)
    if "n_out" in doc:
        if "n" in given:
            raise SceneFileError(f"{path}: 'n_out' and 'output.n' both given; give one")
        given["n"] = doc["n_out"]
    if "times" in given and set(given) - {"times"}:
        raise SceneFileError(f"{path}: 'output.times' lists the times: it takes no "
                             f"{', '.join(sorted(set(given) - {'times'}))}")
    try:
        t = output_times(t_end, **given)
    except (ValueError, TypeError) as exc:
        raise SceneFileError(f"{path}: [output]: {exc}") from None
    if "times" in given:
        label = f"{t.size} listed times"
    elif given.get("spacing") == "log":
        label = f"{t.size} times: 0 and log-spaced {given['t_first']:g} ... {t_end:g} s"
    else:
        label = f"{t.size} uniform times over 0 ... {t_end:g} s"
    return t, label


def _read_custom(path: Path, doc: dict) -> CustomScene:
    for key, value in doc.items():
        if key in _CUSTOM_TABLES or key == "material":
            continue
        if key not in _CUSTOM_KEYS:
            raise SceneFileError(f"{path}: unknown key '{key}' for a custom scene; known: "
                                 f"{', '.join(sorted([*_CUSTOM_KEYS, *_CUSTOM_TABLES]))}")
        _check_type(path, key, value, _CUSTOM_KEYS[key])
    per_link = "material" in doc
    for key in ("spectrum", "energy"):
        if per_link and key in doc:
            raise SceneFileError(f"{path}: '{key}' and [[material]] both given: with "
                                 f"materials each [[material]] gives its own {key}")
    grouped = "load_group" in doc
    tables = {k: _table(path, doc, k, required=k == "network"
                        or (k == "load" and not grouped)
                        or (k == "spectrum" and not per_link))
              for k in _CUSTOM_TABLES if k != "load_group"}
    solver, solver_keys = _solver(path, doc, tables["solver"])
    current = "network"
    try:
        net = _network(path, tables["network"])
        current = "material" if per_link else "spectrum"
        spec = (_materials(path, doc["material"], net) if per_link
                else _spectrum(path, tables["spectrum"]))
        current = "load"
        load = _load_groups(path, doc) if grouped else _load(path, tables["load"])
        current = "scene"
        control = {} if grouped else {"control": doc.get("control", "force")}
        scene = Scene(net, spec, load, strain=doc.get("strain", "linear"),
                      energy=None if per_link else doc.get("energy", "quadratic"),
                      t_end=doc.get("t_end", 80.0), mass=doc.get("mass"),
                      damping=doc.get("damping"), **control)
    except SceneFileError:
        raise
    except TypeError as exc:
        raise SceneFileError(f"{path}: [{current}]: {exc}") from None
    except (ValueError, OSError) as exc:
        where = f"[{current}]" if current != "scene" else "scene"
        text = str(exc)
        if grouped:  # the Scene names a group load[i]: the file's table is load_group[i]
            text = re.sub(r"\bload\[(\d+)\]", r"load_group[\1]", text)
        raise SceneFileError(f"{path}: {where}: {text}") from None
    t, label = _output(path, doc, tables["output"], scene.t_end)
    return CustomScene(scene, solver, t, label, str(path), solver_keys)


def run_custom(cs: CustomScene) -> SceneResult:
    """Solve a scene read from a file; tabulate the response and the load."""
    sol = solve(cs.scene, t_eval=cs.t_eval, **cs.solver.solve_kwargs(1e-8))
    res = SceneResult("custom")
    grouped = np.ndim(sol.load) == 2
    first = sol.load[:, 0] if grouped else sol.load  # with load groups: the first group's
    res.tables["response"] = (["t", "load", "response"], np.column_stack([sol.t, first,
                                                                       sol.response]))
    if grouped:  # every group: one row per time and group (as Solution.save writes)
        n_t, n_g = sol.load.shape
        res.tables["groups"] = (["t", "group", "load", "response"], np.column_stack(
            [np.repeat(sol.t, n_g), np.tile(np.arange(n_g), n_t), sol.load.reshape(-1),
             sol.responses.reshape(-1)]))
    res.numbers.update({"scene": cs.scene.summary(), "source": cs.source,
                        "method": sol.method, "output_times": cs.output,
                        "response_min": float(sol.response.min()),
                        "response_max": float(sol.response.max()),
                        "response_final": float(sol.response[-1]),
                        "steps": sol.stats.steps,
                        "wall_time_s": sol.stats.wall_time})
    res.data.update(control=cs.scene.control, solution=sol, network=cs.scene.net)
    return res
