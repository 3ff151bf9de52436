"""The paper's scenes (creep, moduli, hysteresis, strain map) and scenes read from TOML.

Every built-in scene is described by a :class:`Params` (plain, picklable values), run by
``run_<scene>(params, ...)`` and returns a :class:`SceneResult`: tables (written as CSV),
numbers (written as JSON / Markdown) and the data a figure needs.  Choices the paper
leaves open are made here and stated in the result's ``notes``.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Callable

import numpy as np

from ..analysis import moduli as analysis
from ..model.loads import Cosine, OnOff, Step, Triangle
from ..model.network import Network, chain, device, lattice
from ..model.scene import Scene
from ..solve import solve
from ..model.spectrum import Prony
from .sweep import sweep

__all__ = ["SCENES", "Params", "SceneResult", "SceneFileError", "ModulusTask",
           "build_network", "paper_spectrum", "static_compliance", "run_scene",
           "read_scene_file", "run_creep", "run_moduli", "run_hysteresis", "run_strainmap",
           "run_custom"]

SCENES = ("creep", "moduli", "hysteresis", "strainmap")

#: The paper's instantaneous elastic deformation in the creep test ("about 6e-4 units").
PAPER_CREEP_JUMP = 6e-4
#: The paper's triangle-wave slope, force per node per second.
PAPER_SLOPE = 1.0 / (2.0 * math.pi)


class SceneFileError(ValueError):
    """A scene file that cannot be read; the message names the file and the key."""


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
    control : {"force", "displacement"}
        Moduli only: drive of the *device*; the lattice is always also run under force.
    method : str
        Solver name for :func:`kelvinnet.solve`.
    rtol : float, optional
        Solver tolerance; default 1e-10 for moduli, 1e-8 otherwise.
    amplitude : float, optional
        Force per loaded node: creep default gives the paper's 6e-4 instantaneous
        deformation; moduli default 1.
    period : float
        Hysteresis triangle period (s); its peak is ``slope * period / 4``.
    cycles : int
        Hysteresis cycles.
    omegas : tuple of float, optional
        Moduli angular frequencies (rad/s); default a log sweep over 1e-4 ... 1e1
        and the paper's 0-6 Hz.
    lattice_points : int
        How many of the log-sweep frequencies the lattice is run at.
    quick : bool
        Fewer frequencies and output samples (tests, smoke runs).
    """

    size: int = 20
    reading: str = "3^n"
    strain: str | None = None
    energy: str = "quadratic"
    control: str = "displacement"
    method: str = "ida"
    rtol: float | None = None
    amplitude: float | None = None
    period: float = 1.0
    cycles: int = 3
    omegas: tuple[float, ...] | None = None
    lattice_points: int = 6
    quick: bool = False

    def __post_init__(self) -> None:
        if isinstance(self.size, bool) or not isinstance(self.size, int) or self.size < 2:
            raise ValueError(f"size must be an integer >= 2, got {self.size!r}")
        if isinstance(self.cycles, bool) or not isinstance(self.cycles, int) or self.cycles < 1:
            raise ValueError(f"cycles must be an integer >= 1, got {self.cycles!r}")
        if not (isinstance(self.period, (int, float)) and self.period > 0):
            raise ValueError(f"period must be positive, got {self.period!r}")
        if self.rtol is not None and not (isinstance(self.rtol, (int, float)) and self.rtol > 0):
            raise ValueError(f"rtol must be positive, got {self.rtol!r}")
        if self.omegas is not None:
            om = np.asarray(self.omegas, dtype=float)
            if om.ndim != 1 or om.size == 0 or np.any(~np.isfinite(om)) or np.any(om <= 0):
                raise ValueError(f"omegas must be positive numbers, got {self.omegas!r}")
        if self.control not in ("force", "displacement"):
            raise ValueError(f"unknown control {self.control!r}; choose 'force' or 'displacement'")
        paper_spectrum(self.reading)  # validates the reading

    def spectrum(self) -> Prony:
        return paper_spectrum(self.reading)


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


def build_network(spec: dict[str, Any] | tuple) -> Network:
    """A network from a picklable description: ``("device",)``, ``("chain", n)`` or
    ``("lattice", nx, ny)``."""
    kind, *args = spec
    if kind == "device":
        return device()
    if kind == "chain":
        return chain(*args)
    if kind == "lattice":
        return lattice(*args)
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
    if p.omegas is not None:
        log_w, hz_w = np.sort(np.asarray(p.omegas, dtype=float)), np.zeros(0)
    else:
        log_w, hz_w = default_omegas(p.quick)
    omegas = np.concatenate([log_w, hz_w])
    n_lat = min(p.lattice_points if not p.quick else 3, log_w.size)
    lat_w = log_w[np.unique(np.linspace(0, log_w.size - 1, n_lat).round().astype(int))]
    net = ("lattice", p.size, p.size)
    tasks = [ModulusTask(float(w), ("device",), spec, p.control, p.method, rtol) for w in omegas]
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
        ["omega_rad_s", "f_hz", "E_storage_exact", "E_loss_exact", "E_storage_run",
         "E_loss_run", "rel_err_storage", "rel_err_loss", "fit_residual", "steps"],
        np.column_stack([omegas, omegas / (2 * math.pi), Ep, Epp, dEp, dEpp, err_p, err_pp,
                         [r.fit_residual for r in dev], [r.steps for r in dev]]))
    res.tables["moduli_lattice"] = (
        ["omega_rad_s", "E_storage_run", "E_loss_run", "tan_delta_run", "tan_delta_device",
         "rel_err_tan_delta", "E_storage_scaled", "E_loss_scaled", "steps"],
        np.column_stack([lat_w, lEp, lEpp, lEpp / lEp, tan_dev, tan_err,
                         lEp * c * spec.modulus, lEpp * c * spec.modulus,
                         [r.steps for r in lat]]))
    in_range = (omegas >= 1e-4 * (1 - 1e-12)) & (omegas <= 1e1 * (1 + 1e-12))
    res.numbers.update({
        "device_control": p.control, "rtol": rtol, "lattice": f"{p.size}x{p.size}",
        "omega_min": float(omegas.min()), "omega_max": float(omegas.max()),
        "max_rel_err_storage": float(err_p.max()), "max_rel_err_loss": float(err_pp.max()),
        "max_rel_err_1e-4_to_1e1": float(max(err_p[in_range].max(initial=0.0),
                                             err_pp[in_range].max(initial=0.0))),
        "lattice_static_compliance": c,
        "lattice_max_rel_err_tan_delta": float(tan_err.max()),
        "lattice_max_rel_err_scaled_modulus": float(scaled_err.max()),
        "runs": len(tasks),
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
    """Creep and recovery of the ``size x size`` lattice: force on for ``[t_on, t_off)``.

    The force per top node defaults to the one whose instantaneous (elastic) mean
    top displacement is the paper's 6e-4, from the lattice's static compliance.
    """
    spec = p.spectrum()
    strain = p.strain or "linear"
    net = lattice(p.size, p.size)
    c = static_compliance(net, spec.modulus)
    amp = p.amplitude if p.amplitude is not None else PAPER_CREEP_JUMP / c
    scene = Scene(net, spec, OnOff(amp, t_on, t_off), strain=strain, energy=p.energy,
                  t_end=t_end)
    n = n_out or (161 if p.quick else 801)
    t = np.linspace(0.0, t_end, n)
    sol = solve(scene, method=p.method, rtol=p.rtol or 1e-8, t_eval=t)
    res = SceneResult("creep")
    cols = [t, sol.load, sol.response]
    names = ["t_s", "force_per_node", "mean_top_displacement"]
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
        "lattice": f"{p.size}x{p.size}", "strain": strain, "force_per_node": amp,
        "static_compliance": c, "instantaneous_deformation": float(sol.response[0]),
        "deformation_before_unload": float(sol.response[i_off - 1]),
        "deformation_after_unload": float(sol.response[i_off]),
        "final_deformation": float(sol.response[-1]), "steps": sol.stats.steps,
        "wall_time_s": sol.stats.wall_time,
    })
    res.data.update(t_on=t_on, t_off=t_off)
    if p.amplitude is None:
        res.notes.append(
            f"Force per top node F = 6e-4 / c = {amp:.6g}, with c = {c:.6g} the static "
            f"compliance of the {p.size}x{p.size} lattice (mean top displacement per unit "
            f"force per node), so the instantaneous deformation is the paper's 6e-4.")
    return res


# -- hysteresis and strain map -----------------------------------------------------------
def _hysteresis_solution(p: Params):
    spec = p.spectrum()
    strain = p.strain or "green"
    net = lattice(p.size, p.size)
    load = Triangle(PAPER_SLOPE, float(p.period))
    t_end = p.cycles * float(p.period)
    per_cycle = 160 if p.quick else 400  # a multiple of 4: every kink is an output time
    t = np.linspace(0.0, t_end, p.cycles * per_cycle + 1)
    scene = Scene(net, spec, load, strain=strain, energy=p.energy, t_end=t_end)
    return scene, solve(scene, method=p.method, rtol=p.rtol or 1e-8, t_eval=t)


def run_hysteresis(p: Params) -> SceneResult:
    """Triangle-wave force (slope +-1/(2 pi), zero mean) on the lattice, ``cycles`` cycles.

    Per cycle: the work of the top forces ``n_top * int F d(mean u)`` (energy
    dissipated, the loop being nearly closed) and the enclosed loop area.
    """
    scene, sol = _hysteresis_solution(p)
    res = SceneResult("hysteresis")
    _hysteresis_numbers(res, scene, sol, p)
    return res


def _hysteresis_numbers(res: SceneResult, scene: Scene, sol, p: Params) -> None:
    n_top = scene.net.loaded.size
    period = float(p.period)
    energy, area = [], []
    for k in range(p.cycles):
        idx = analysis.last_cycle(sol.t, period, cycle=k)
        energy.append(n_top * analysis.cycle_energy(sol.t[idx], sol.response[idx], scene.load))
        area.append(n_top * analysis.loop_area(sol.response[idx], sol.load[idx]))
    energy, area = np.array(energy), np.array(area)
    res.tables["hysteresis"] = (["t_s", "force_per_node", "mean_top_displacement"],
                                np.column_stack([sol.t, sol.load, sol.response]))
    res.tables["hysteresis_cycles"] = (["cycle", "energy_per_cycle", "loop_area", "rel_diff"],
                                       np.column_stack([np.arange(1, p.cycles + 1), energy, area,
                                                        np.abs(area / energy - 1)]))
    res.numbers.update({
        "lattice": f"{p.size}x{p.size}", "strain": scene.strain, "slope": PAPER_SLOPE,
        "period_s": period, "peak_force_per_node": scene.load.amplitude, "cycles": p.cycles,
        "energy_per_cycle": energy.tolist(), "loop_area": area.tolist(),
        "max_rel_diff_energy_vs_area": float(np.max(np.abs(area / energy - 1))),
        "steps": sol.stats.steps, "wall_time_s": sol.stats.wall_time,
    })
    res.notes.append(
        f"Triangle period {period:g} s (peak {scene.load.amplitude:.4g} per node; the paper "
        "gives only the slope). Under green strain the compressive half-cycle of a tall "
        "lattice loses stability near 0.05-0.08 per node (20x20), which bounds the period.")
    res.notes.append(
        "Energy per cycle = n_top * int F d(mean u) from [F u] - int u F' dt with the exact "
        "load rate (Simpson per linear piece); loop area = shoelace area of the sampled "
        "(u, F) polygon. They differ by the loop's drift (not yet periodic) and O(h^2).")


def run_strainmap(p: Params) -> SceneResult:
    """Link strain over the lattice at the last peak of the hysteresis run."""
    scene, sol = _hysteresis_solution(p)
    res = SceneResult("strainmap")
    t_peak = (p.cycles - 1) * float(p.period) + float(p.period) / 4
    k = int(np.argmin(np.abs(sol.t - t_peak)))
    net = scene.net
    X = net.positions
    U = sol.displacement[k]
    res.tables["strainmap"] = (
        ["link", "node_a", "node_b", "xa", "ya", "xb", "yb", "strain", "stress"],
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
    "control": (str,), "method": (str,), "rtol": (int, float), "amplitude": (int, float),
    "period": (int, float), "cycles": (int,), "omegas": (list,), "lattice_points": (int,),
    "quick": (bool,),
}

_CUSTOM_TABLES = {
    "network": {"type": (str,), "n": (int,), "nx": (int,), "ny": (int,)},
    "spectrum": {"reading": (str,), "taus": (list,), "gamma0": (int, float),
                 "gammas": (list,), "modulus": (int, float)},
    "load": {"type": (str,), "amplitude": (int, float), "t_on": (int, float),
             "t_off": (int, float), "omega": (int, float), "slope": (int, float),
             "period": (int, float)},
}
_CUSTOM_KEYS = {"scene": (str,), "strain": (str,), "energy": (str,), "control": (str,),
                "t_end": (int, float), "method": (str,), "rtol": (int, float),
                "n_out": (int,)}


@dataclass(frozen=True)
class CustomScene:
    """A scene fully described in a TOML file (``scene = "custom"``)."""

    scene: Scene
    method: str
    rtol: float
    n_out: int
    source: str


def _check_type(path: Path, key: str, value, types: tuple[type, ...]) -> None:
    ok = isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
    if not ok:
        names = " or ".join(t.__name__ for t in types)
        raise SceneFileError(f"{path}: key '{key}' must be {names}, got {value!r}")


def read_scene_file(path: str | Path) -> tuple[str, Params | CustomScene]:
    """Read a scene file.

    ``scene = "<creep|moduli|hysteresis|strainmap>"`` with any :class:`Params` field as a
    top-level key runs a built-in scene; ``scene = "custom"`` with tables ``[network]``
    (``type`` = device | chain | lattice, ``n`` / ``nx``, ``ny``), ``[spectrum]``
    (``reading`` or ``taus``, ``gamma0``, ``gammas``, ``modulus``), ``[load]``
    (``type`` = step | onoff | cosine | triangle and its parameters) and the keys
    ``strain``, ``energy``, ``control``, ``t_end``, ``method``, ``rtol``, ``n_out``
    describes any scene.

    Raises
    ------
    SceneFileError
        Unreadable or malformed file, unknown or mistyped key; the message names the
        file and the key.
    """
    path = Path(path)
    try:
        with path.open("rb") as f:
            doc = tomllib.load(f)
    except tomllib.TOMLDecodeError as exc:
        raise SceneFileError(f"{path}: not valid TOML: {exc}") from None
    except OSError as exc:
        raise SceneFileError(f"{path}: cannot read: {exc.strerror or exc}") from None
    if "scene" not in doc:
        raise SceneFileError(f"{path}: missing key 'scene' (one of {', '.join(SCENES)}, custom)")
    name = doc["scene"]
    _check_type(path, "scene", name, (str,))
    if name == "custom":
        return name, _read_custom(path, doc)
    if name not in SCENES:
        raise SceneFileError(f"{path}: key 'scene': unknown scene {name!r}; choose one of "
                             f"{', '.join(SCENES)}, custom")
    kwargs = {}
    for key, value in doc.items():
        if key == "scene":
            continue
        if key not in _PARAM_TYPES:
            raise SceneFileError(f"{path}: unknown key '{key}' for scene {name!r}; known: "
                                 f"{', '.join(sorted(_PARAM_TYPES))}")
        _check_type(path, key, value, _PARAM_TYPES[key])
        kwargs[key] = tuple(value) if key == "omegas" else value
    try:
        return name, Params(**kwargs)
    except ValueError as exc:
        raise SceneFileError(f"{path}: {exc}") from None


def _table(path: Path, doc: dict, name: str) -> dict:
    if name not in doc:
        raise SceneFileError(f"{path}: missing table [{name}]")
    table = doc[name]
    if not isinstance(table, dict):
        raise SceneFileError(f"{path}: key '{name}' must be a table")
    for key, value in table.items():
        if key not in _CUSTOM_TABLES[name]:
            raise SceneFileError(f"{path}: unknown key '{name}.{key}'; known: "
                                 f"{', '.join(sorted(_CUSTOM_TABLES[name]))}")
        _check_type(path, f"{name}.{key}", value, _CUSTOM_TABLES[name][key])
    return table


def _require(path: Path, table: dict, prefix: str, key: str):
    if key not in table:
        raise SceneFileError(f"{path}: missing key '{prefix}.{key}'")
    return table[key]


def _read_custom(path: Path, doc: dict) -> CustomScene:
    for key, value in doc.items():
        if key in _CUSTOM_TABLES:
            continue
        if key not in _CUSTOM_KEYS:
            raise SceneFileError(f"{path}: unknown key '{key}' for a custom scene; known: "
                                 f"{', '.join(sorted([*_CUSTOM_KEYS, *_CUSTOM_TABLES]))}")
        _check_type(path, key, value, _CUSTOM_KEYS[key])
    net_t, spec_t, load_t = (_table(path, doc, k) for k in ("network", "spectrum", "load"))
    current = "network"
    try:
        kind = _require(path, net_t, "network", "type")
        if kind == "device":
            net = device()
        elif kind == "chain":
            net = chain(_require(path, net_t, "network", "n"))
        elif kind == "lattice":
            net = lattice(_require(path, net_t, "network", "nx"),
                          _require(path, net_t, "network", "ny"))
        else:
            raise SceneFileError(f"{path}: key 'network.type': unknown network {kind!r}; "
                                 "choose device, chain or lattice")
        current = "spectrum"
        if "taus" in spec_t:
            spec = Prony(spec_t["taus"], gamma0=spec_t.get("gamma0", 0.25),
                         gammas=spec_t.get("gammas"), modulus=spec_t.get("modulus", 1.0))
        else:
            spec = paper_spectrum(spec_t.get("reading", "3^n"))
        current = "load"
        ltype = _require(path, load_t, "load", "type")
        args = {k: v for k, v in load_t.items() if k != "type"}
        makers = {"step": Step, "onoff": OnOff, "cosine": Cosine, "triangle": Triangle}
        if ltype not in makers:
            raise SceneFileError(f"{path}: key 'load.type': unknown load {ltype!r}; choose "
                                 f"{', '.join(makers)}")
        allowed = {f.name for f in fields(makers[ltype])}
        for k in args:
            if k not in allowed:
                raise SceneFileError(f"{path}: key 'load.{k}' does not apply to a {ltype} load "
                                     f"(takes {', '.join(sorted(allowed))})")
        load = makers[ltype](**args)
        current = "scene"
        scene = Scene(net, spec, load, strain=doc.get("strain", "linear"),
                      energy=doc.get("energy", "quadratic"),
                      control=doc.get("control", "force"), t_end=doc.get("t_end", 80.0))
    except SceneFileError:
        raise
    except TypeError as exc:
        raise SceneFileError(f"{path}: [{current}]: {exc}") from None
    except ValueError as exc:
        where = f"[{current}]" if current != "scene" else "scene"
        raise SceneFileError(f"{path}: {where}: {exc}") from None
    n_out = doc.get("n_out", 401)
    if n_out < 2:
        raise SceneFileError(f"{path}: key 'n_out' must be >= 2, got {n_out}")
    rtol = doc.get("rtol", 1e-8)
    if rtol <= 0:
        raise SceneFileError(f"{path}: key 'rtol' must be positive, got {rtol}")
    return CustomScene(scene, doc.get("method", "ida"), float(rtol), int(n_out), str(path))


def run_custom(cs: CustomScene) -> SceneResult:
    """Solve a scene read from a file; tabulate the response and the load."""
    t = np.linspace(0.0, cs.scene.t_end, cs.n_out)
    sol = solve(cs.scene, method=cs.method, rtol=cs.rtol, t_eval=t)
    res = SceneResult("custom")
    label = "mean_loaded_displacement" if cs.scene.control == "force" else "total_reaction"
    res.tables["response"] = (["t_s", "load", label], np.column_stack([sol.t, sol.load,
                                                                       sol.response]))
    res.numbers.update({"scene": cs.scene.summary(), "source": cs.source,
                        "method": sol.method, "rtol": cs.rtol,
                        "response_min": float(sol.response.min()),
                        "response_max": float(sol.response.max()),
                        "response_final": float(sol.response[-1]),
                        "steps": sol.stats.steps,
                        "wall_time_s": sol.stats.wall_time})
    res.data["control"] = cs.scene.control
    return res


def with_overrides(p: Params, **overrides) -> Params:
    """``p`` with the non-``None`` overrides applied."""
    return replace(p, **{k: v for k, v in overrides.items() if v is not None})
