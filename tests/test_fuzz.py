"""Random scenes from a fixed seed: valid ones solve, and two linear-solver
paths agree to a bound tied to ``rtol``; invalid ones raise a ``ValueError`` naming the
parameter; nothing else ever escapes.

Valid scenes are drawn where the problem is well posed: small strains on the
nonlinear measures (no buckling, no limit point), loads of a few periods (a bounded
run time), any spectrum of up to four arms over six decades, any tolerance in
``[1e-10, 1e-5]``, default, random or single-point output grids.  Invalid ones are a
valid draw with one argument replaced by a bad value of a kind a user would type.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pytest

import kelvinnet as kn

SEED = 20261215
LAWS = [("linear", "quadratic"), ("green", "quadratic"), ("stretch", "fung")]
N_VALID = 36
N_INVALID = 80
#: the two paths' responses may differ by this many rtol of the response's scale: each
#: path keeps its local error below rtol per step, and the global error of a decaying,
#: well-conditioned problem stays within a few dozen local errors (with this seed the
#: largest disagreement is 5 rtol)
AGREEMENT = 100.0


@dataclass
class Draw:
    """One scene and the solve arguments, as keyword dictionaries (so that one entry
    can be replaced by a bad value)."""

    net: tuple
    spec: dict
    load: tuple
    scene: dict
    solve: dict = field(default_factory=dict)

    def build(self):
        make_net, net_args = self.net
        kind, load_args = self.load
        scene = kn.Scene(make_net(*net_args), kn.Prony(**self.spec), kind(**load_args),
                         **self.scene)
        return scene

    def __repr__(self) -> str:
        return (f"{self.net[0].__name__}{self.net[1]}, Prony({self.spec}), "
                f"{self.load[0].__name__}({self.load[1]}), {self.scene}, {self.solve}")


def draw_valid(rng: np.random.Generator) -> Draw:
    kind = rng.choice(["device", "chain", "lattice"])
    if kind == "device":
        net = (kn.device, ())
    elif kind == "chain":
        net = (kn.chain, (int(rng.integers(1, 7)),))
    else:
        net = (kn.lattice, (int(rng.integers(2, 5)), int(rng.integers(2, 5))))
    n_arms = int(rng.integers(0, 5))
    taus = np.sort(10.0 ** rng.uniform(-2, 4, n_arms))
    gamma0 = float(rng.choice([0.0, rng.uniform(0.05, 0.95), 1.0])) if n_arms else 1.0
    weights = rng.uniform(0.1, 1.0, n_arms)
    gammas = (1.0 - gamma0) * weights / weights.sum() if n_arms else np.zeros(0)
    spec = dict(taus=taus.tolist(), gamma0=gamma0, gammas=gammas.tolist(),
                modulus=float(rng.choice([1.0, 2.5])))
    # Each (law, modulus, dimension) is a loop printed and compiled once per process
    # (about a second each): half the draws linear, the nonlinear laws on one modulus.
    strain, energy = LAWS[int(rng.choice(len(LAWS), p=[0.5, 0.25, 0.25]))]
    if strain != "linear" or energy != "quadratic":
        spec["modulus"] = 1.0
    control = str(rng.choice(["force", "displacement"]))
    t_end = float(10.0 ** rng.uniform(-1, 2))
    # strains of about 1e-3: far from the limit points of every law and measure
    amp = float(rng.choice([-1.0, 1.0]) * 10.0 ** rng.uniform(-4, -3))
    amp *= spec["modulus"] if control == "force" else 1.0
    load_kind = rng.choice(["step", "onoff", "cosine", "triangle"])
    if load_kind == "step":
        load = (kn.Step, dict(amplitude=amp, t_on=float(rng.choice([0.0, rng.uniform(0, t_end)]))))
    elif load_kind == "onoff":
        t_on = float(rng.choice([0.0, rng.uniform(0, 0.5 * t_end)]))
        load = (kn.OnOff, dict(amplitude=amp, t_on=t_on,
                               t_off=float(rng.choice([t_end, rng.uniform(t_on, t_end) + 1e-3 * t_end]))))
    elif load_kind == "cosine":
        load = (kn.Cosine, dict(amplitude=amp, omega=float(rng.uniform(0.1, 40.0) / t_end)))
    else:
        period = float(t_end / rng.uniform(0.3, 4.0))
        load = (kn.Triangle, dict(slope=4 * amp / period, period=period))
    grid = rng.choice(["default", "random", "end", "breakpoints"])
    if grid == "default":
        t_eval = None
    elif grid == "end":
        t_eval = [t_end]
    else:
        pts = rng.uniform(0, t_end, int(rng.integers(2, 30)))
        if grid == "breakpoints":
            pts = np.concatenate([pts, [0.0, t_end] + [v for k, v in load[1].items()
                                                       if k in ("t_on", "t_off")]])
        t_eval = np.unique(np.clip(pts, 0.0, t_end)).tolist()
    return Draw(net=net, spec=spec, load=load,
                scene=dict(strain=strain, energy=energy, control=control, t_end=t_end),
                solve=dict(rtol=float(10.0 ** rng.uniform(-10, -5)), t_eval=t_eval))


#: (where, key, bad value, the name the message must carry)
BAD_VALUES: list[tuple[str, str, object, str]] = [
    ("spec", "taus", [-1.0, 2.0], "taus"), ("spec", "taus", [2.0, 2.0], "taus"),
    ("spec", "taus", ["1", "2"], "taus"), ("spec", "taus", [np.nan], "taus"),
    ("spec", "taus", [1e-200], "taus"), ("spec", "taus", [[1.0, 2.0]], "taus"),
    ("spec", "gamma0", 1.5, "gamma0"), ("spec", "gamma0", -0.1, "gamma0"),
    ("spec", "gamma0", True, "gamma0"), ("spec", "gamma0", "0.3", "gamma0"),
    ("spec", "gamma0", np.inf, "gamma0"), ("spec", "modulus", 0.0, "modulus"),
    ("spec", "modulus", -2.0, "modulus"), ("spec", "modulus", "1", "modulus"),
    ("spec", "gammas", [0.5, 0.7], "gammas"),
    ("load", "amplitude", np.nan, "amplitude"), ("load", "amplitude", "1", "amplitude"),
    ("load", "amplitude", True, "amplitude"), ("load", "amplitude", np.inf, "amplitude"),
    ("load", "t_on", -1.0, "t_on"), ("load", "t_on", 5e-324, "t_on"),
    ("load", "t_on", None, "t_on"), ("load", "t_off", 0.0, "t_off"),
    ("load", "omega", 0.0, "omega"), ("load", "omega", -1.0, "omega"),
    ("load", "omega", 1e300, "omega"), ("load", "period", 0.0, "period"),
    ("load", "period", 1e-300, "period"), ("load", "slope", 0.0, "slope"),
    ("scene", "t_end", 0.0, "t_end"), ("scene", "t_end", -5.0, "t_end"),
    ("scene", "t_end", 1e-300, "t_end"), ("scene", "t_end", np.nan, "t_end"),
    ("scene", "t_end", "80", "t_end"), ("scene", "strain", "cauchy", "strain"),
    ("scene", "energy", "neo-hooke", "energy"), ("scene", "control", "velocity", "control"),
    ("solve", "rtol", 0.0, "rtol"), ("solve", "rtol", 1.0, "rtol"),
    ("solve", "rtol", 10.0, "rtol"), ("solve", "rtol", 1e-20, "rtol"),
    ("solve", "rtol", "1e-8", "rtol"), ("solve", "rtol", np.nan, "rtol"),
    ("solve", "atol", -1e-9, "atol"), ("solve", "atol", 0.0, "atol"),
    ("solve", "t_eval", [1.0, 0.5], "t_eval"), ("solve", "t_eval", [-1.0, 0.0], "t_eval"),
    ("solve", "t_eval", [], "t_eval"), ("solve", "t_eval", [np.nan], "t_eval"),
    ("solve", "t_eval", [[0.0, 1.0]], "t_eval"), ("solve", "t_eval", [0.0, 1e9], "t_eval"),
    ("solve", "linsolver", "lu", "linsolver"), ("solve", "method", "euler", "method"),
    ("net", "chain", 0, "n"), ("net", "chain", True, "n"), ("net", "chain", 2.5, "n"),
    ("net", "lattice", (1, 4), "nx"), ("net", "lattice", (3, "4"), "ny"),
]


def draw_invalid(rng: np.random.Generator) -> tuple[Draw, str, str]:
    """A valid draw with one argument replaced; returns it, the expected name, and a label."""
    while True:
        base = draw_valid(rng)
        where, key, bad, name = BAD_VALUES[int(rng.integers(len(BAD_VALUES)))]
        if where == "spec":
            if key == "gammas" and len(base.spec["taus"]) != 2:
                continue
            if key == "taus":
                base.spec.pop("gammas")  # their count follows the taus
                base.spec["gamma0"] = 0.25
            base.spec[key] = bad
        elif where == "load":
            kind, args = base.load
            if key not in args:
                continue
            args[key] = bad
        elif where == "scene":
            base.scene[key] = bad
        elif where == "solve":
            base.solve[key] = bad
        else:
            base.net = ((kn.chain, (bad,)) if key == "chain" else (kn.lattice, tuple(bad)))
        return base, name, f"{where}.{key}={bad!r}"


def solve(draw: Draw, scene, linsolver: str):
    return kn.solve(scene, linsolver=linsolver, **draw.solve)


def peak_response(draw: Draw, scene) -> float:
    """The scale of the response: the instantaneous (elastic) response of the network
    to the load's peak, by a static solve of the same network and law without arms.
    The outputs alone may miss it (one output late in a recovery sees a small
    displacement that was reached from a large one, with that one's absolute error)."""
    elastic = kn.Prony([], gamma0=1.0, modulus=scene.spec.modulus)
    step = kn.Scene(scene.net, elastic, kn.Step(scene.load.peak), strain=scene.strain,
                    energy=scene.energy, control=scene.control, t_end=1.0)
    return float(abs(kn.solve(step, t_eval=[1.0]).response[0]))


def paths_for(scene, rng: np.random.Generator) -> list[str]:
    """Two of the linear-solver paths that can run the scene (the embedded driver says
    itself when it cannot: non-affine loads, or a band it cannot factorize)."""
    from kelvinnet.assembly import Assembly
    from kelvinnet.solvers.schur import SchurPreconditioner
    from kelvinnet.solvers.sundials.embedded import embedded_unavailable

    paths = ["sparse", "schur"]
    asm = Assembly(scene)
    if asm.N and embedded_unavailable(asm, SchurPreconditioner(asm),
                                      scene.load.pieces(scene.t_end)) is None:
        paths.append("embedded")
    return list(rng.choice(paths, size=2, replace=False))


def test_fuzz_valid_scenes_solve_and_two_paths_agree():
    rng = np.random.default_rng(SEED)
    t0 = time.perf_counter()
    worst = 0.0
    for i in range(N_VALID):
        draw = draw_valid(rng)
        scene = draw.build()
        first, second = paths_for(scene, rng)
        try:
            t1 = time.perf_counter()
            a = solve(draw, scene, first)
            b = solve(draw, scene, second)
            print(f"draw {i}: {first}/{second} {time.perf_counter() - t1:.2f} s "
                  f"{a.stats.steps} steps; {draw!r}"[:300])
        except Exception as exc:  # a valid scene must solve: report which one did not
            pytest.fail(f"draw {i} ({draw!r}) on {first}/{second} raised "
                        f"{type(exc).__name__}: {exc}")
        scale = max(np.max(np.abs(a.response)), peak_response(draw, scene))
        ratio = np.max(np.abs(a.response - b.response)) / scale / draw.solve["rtol"]
        print(f"   disagreement {ratio:.3g} rtol")
        worst = max(worst, ratio)
        assert ratio <= AGREEMENT, (i, draw, first, second, ratio)
        assert np.all(np.isfinite(a.response)) and a.t.size == b.t.size
    print(f"{N_VALID} valid draws in {time.perf_counter() - t0:.1f} s; "
          f"largest disagreement {worst:.2f} rtol")


def test_fuzz_invalid_scenes_raise_value_error_naming_the_parameter():
    rng = np.random.default_rng(SEED + 1)
    for i in range(N_INVALID):
        draw, name, label = draw_invalid(rng)
        try:
            scene = draw.build()
            method = draw.solve.pop("method", "ida")
            kn.solve(scene, method=method, **draw.solve)
        except ValueError as exc:
            assert name in str(exc), (i, label, str(exc))
        except Exception as exc:  # anything but a ValueError escaping is the bug
            pytest.fail(f"draw {i} ({label}; {draw!r}) raised {type(exc).__name__}: {exc}")
        else:
            pytest.fail(f"draw {i} ({label}; {draw!r}) was accepted")
