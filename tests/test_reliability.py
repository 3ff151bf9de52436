"""Valid runs that used to fail, and inputs that used to slip through.

Every reference here is computed in the test, independently of the package: the
internal-variable ODE of a device under a cosine force by its matrix exponential, the
hereditary integral of ``G(t)`` against a cosine strain in closed form, and creep and
recovery by the matrix exponential of the unit-stress system.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

import kelvinnet as kn

PAPER = kn.Prony.paper()


def rel_err(a, ref) -> float:
    return float(np.max(np.abs(np.asarray(a) - ref)) / np.max(np.abs(ref)))


def arm_system(spec: kn.Prony) -> tuple[np.ndarray, np.ndarray]:
    """A device under force ``F(t)``: ``u = (F + sum Q)/K``, ``Q_n' = (gamma_n K u - Q_n)/tau_n``,
    i.e. ``Q' = M Q + (gamma/tau) F``."""
    tau, gam = spec.taus, spec.gammas
    M = (np.outer(gam, np.ones_like(gam)) - np.eye(tau.size)) / tau[:, None]
    return M, gam / tau


def device_under_cosine_force(spec: kn.Prony, A: float, w: float, t: np.ndarray) -> np.ndarray:
    """Exact displacement: the steady state ``Re[c e^{iwt}]``, ``c = (iw - M)^-1 b A``, plus
    the transient ``e^{Mt} (Q(0) - Re c)`` that starts it from ``Q(0) = 0``."""
    M, b = arm_system(spec)
    c = np.linalg.solve(1j * w * np.eye(M.shape[0]) - M, b * A)
    Q = np.array([(c * np.exp(1j * w * tk)).real - expm(M * tk) @ c.real for tk in t])
    return (A * np.cos(w * t) + Q.sum(axis=1)) / spec.modulus


def device_under_cosine_strain(spec: kn.Prony, A: float, w: float, t: np.ndarray) -> np.ndarray:
    """Exact reaction ``int_0-^t G(t - s) du(s)`` for ``u = A cos(ws)``, ``s >= 0``: the jump
    ``A G(t)`` plus ``-A w int_0^t G(t - s) sin(ws) ds``, with
    ``int_0^t e^{-a(t-s)} sin(ws) ds = (a sin wt - w cos wt + w e^{-at}) / (a^2 + w^2)``."""
    a = 1.0 / spec.taus
    tt = t[:, None]
    I = (a * np.sin(w * tt) - w * np.cos(w * tt) + w * np.exp(-a * tt)) / (a**2 + w**2)
    arms = spec.gammas * (A * np.exp(-a * tt) - A * w * I)
    return spec.modulus * (spec.gamma0 * A * np.cos(w * t) + arms.sum(axis=1))


# -- item 2: a fast load no longer fails at t = 0 ------------------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("linsolver", ["sparse", "schur"])  # "auto" is "sparse" on a device
@pytest.mark.parametrize("taus", [PAPER.taus, [1e-7, 1e-6, 1e-5]], ids=["paper", "fast"])
def test_fast_cosine_force_runs_and_is_exact(linsolver, taus):
    """``Cosine(1e-3, omega=1e6)`` over 318 periods: the first step was sized from the
    curvature of ``Q`` alone (a tenth of the piece, 200 radians of the load) and IDA
    failed its error test at t = 0 on every path.  The paper spectrum barely relaxes in
    2 ms; the fast one (taus around 1/omega) makes the memory matter."""
    spec = kn.Prony(taus, gamma0=0.25)
    A, w, T = 1e-3, 1e6, 2e-3
    scene = kn.Scene(kn.device(), spec, kn.Cosine(A, w), t_end=T)
    t = np.linspace(0.0, T, 301)
    sol = kn.solve(scene, rtol=1e-10, t_eval=t, linsolver=linsolver)
    assert rel_err(sol.response, device_under_cosine_force(spec, A, w, t)) < 1e-8


def test_first_step_sits_inside_the_load_time_scale():
    """The first step of a piece with a time scale is within ``sqrt(rtol) / omega``, and an
    affine piece keeps the old estimate (a tenth of the piece at most)."""
    from kelvinnet.assembly import Assembly
    from kelvinnet.solvers.newton import equilibrium
    from kelvinnet.solvers.ida import _consistent_rates, _first_step

    for load, bound in ((kn.Cosine(1e-3, 1e6), np.sqrt(1e-8) / 1e6), (kn.Step(1e-3), 0.1 * 2e-3)):
        scene = kn.Scene(kn.device(), PAPER, load, t_end=2e-3)
        asm = Assembly(scene)
        (piece,) = scene.load.pieces(scene.t_end)
        Q = np.zeros((asm.n_links, asm.N))
        x = equilibrium(asm, np.zeros(asm.n_free), Q, float(piece.value(0.0)), 0.0)
        y0 = np.concatenate([x, Q.ravel()])
        yp0 = _consistent_rates(asm, x, Q, piece, 0.0)
        h0 = _first_step(asm, y0, yp0, piece, 1e-8, np.full(asm.n_y, 1e-11))
        assert 0.0 < h0 <= bound


# -- item 3: the step limit does not depend on the output grid ------------------------------
@pytest.mark.slow
@pytest.mark.parametrize("linsolver", ["sparse", "schur"])
def test_long_cosine_with_late_outputs_runs_and_is_exact(linsolver):
    """A displacement ``Cosine(1e-3, 0.4)`` over 344 periods, outputs over the last two
    only, rtol 1e-11: 55k steps before the first output, past IDA's per-output limit
    (it failed at t = 1753).  The reaction against the exact G(t) convolution."""
    A, w, T = 1e-3, 0.4, 2162.8
    scene = kn.Scene(kn.device(), PAPER, kn.Cosine(A, w), control="displacement", t_end=T)
    t = np.linspace(T - 2 * (2 * np.pi / w), T, 201)
    sol = kn.solve(scene, rtol=1e-11, t_eval=t, linsolver=linsolver)
    assert rel_err(sol.response, device_under_cosine_strain(PAPER, A, w, t)) < 1e-8


@pytest.mark.parametrize("linsolver", ["sparse", "schur", "embedded"])
def test_step_budget_does_not_depend_on_the_outputs(linsolver, monkeypatch):
    """With the budget cut below the steps a piece needs, the run fails whether it has
    one output or a thousand (IDA's own limit counted from the last output, so dense
    outputs passed and sparse ones failed); with enough budget both pass and agree."""
    import kelvinnet.solvers.ida as ida

    scene = kn.Scene(kn.device(), PAPER, kn.Cosine(1.0, 1.0), t_end=20.0)
    dense, sparse = np.linspace(0.0, 20.0, 1001), np.array([0.0, 20.0])
    full = kn.solve(scene, rtol=1e-9, t_eval=dense, linsolver=linsolver)
    per_piece = full.stats.steps
    cycles = int(np.ceil(20.0 / (2 * np.pi)))
    monkeypatch.setattr(ida, "MAX_NUM_STEPS", per_piece // (2 * (1 + cycles)))
    for t_eval in (dense, sparse):
        with pytest.raises(kn.SolverError, match="step budget") as info:
            kn.solve(scene, rtol=1e-9, t_eval=t_eval, linsolver=linsolver)
        assert info.value.reason is kn.FailureReason.STEP_LIMIT
        assert 0.0 < info.value.t < 20.0
    monkeypatch.setattr(ida, "MAX_NUM_STEPS", per_piece + 10)
    few = kn.solve(scene, rtol=1e-9, t_eval=sparse, linsolver=linsolver)
    assert abs(few.response[-1] - full.response[-1]) <= 1e-12 * abs(full.response[-1]) + 1e-15


# -- item 8: a breakpoint exactly at t_end reports the right limit -------------------------
METHODS = [("ida", dict(linsolver="sparse")), ("ida", dict(linsolver="schur")),
           ("ida", dict(linsolver="auto")), ("volterra", dict(dt=0.02)),
           ("recursion", dict(dt=0.02)), ("reduced", dict(integrator="RK45"))]
# Fixed-step methods: second order at dt = 0.02 on the paper spectrum.
TOLERANCE = {"ida": 1e-7, "volterra": 1e-4, "recursion": 1e-4, "reduced": 1e-5}


def creep_recovery(spec: kn.Prony, t_on: float, t_end: float) -> tuple[float, float]:
    """Displacement just before and just after the force (1 from ``t_on``) is removed at
    ``t_end``: ``Q`` is continuous, so ``u`` drops by exactly ``1/K``."""
    M, b = arm_system(spec)
    n = M.shape[0]
    # Q' = M Q + b on [t_on, t_end] from Q = 0: the augmented exponential
    aug = np.zeros((n + 1, n + 1))
    aug[:n, :n], aug[:n, n] = M, b
    Q = expm(aug * (t_end - t_on))[:n, n]
    left = (1.0 + Q.sum()) / spec.modulus
    return left, Q.sum() / spec.modulus


@pytest.mark.parametrize("method, options", METHODS, ids=lambda v: str(v))
@pytest.mark.parametrize("t_on", [0.0, 10.0])
def test_force_removed_at_t_end_reports_the_right_limit(method, options, t_on):
    T = 40.0
    scene = kn.Scene(kn.device(), PAPER, kn.OnOff(1.0, t_on, T), t_end=T)
    sol = kn.solve(scene, method=method, t_eval=np.linspace(0.0, T, 5), **options,
                   **({"rtol": 1e-10} if method in ("ida", "reduced") else {}))
    left, right = creep_recovery(PAPER, t_on, T)
    assert sol.load[-1] == 0.0
    assert abs(sol.response[-1] - right) <= TOLERANCE[method] * left, (sol.response[-1], right, left)


@pytest.mark.parametrize("method, options", METHODS, ids=lambda v: str(v))
def test_step_at_t_end_reports_the_right_limit(method, options):
    """``Step(t_on=t_end)`` under displacement control: the reaction at ``t_end`` is the
    instantaneous ``K~ * amplitude``, not the zero before it; under force control the
    displacement is the instantaneous ``amplitude / K~``."""
    T = 5.0
    for control in ("force", "displacement"):
        scene = kn.Scene(kn.device(), PAPER, kn.Step(0.5, t_on=T), control=control, t_end=T)
        sol = kn.solve(scene, method=method, t_eval=[0.0, 2.5, T], **options)
        assert sol.load[-1] == 0.5
        expected = 0.5 * PAPER.modulus if control == "displacement" else 0.5 / PAPER.modulus
        assert sol.response[-1] == pytest.approx(expected, rel=1e-12)
        assert sol.response[1] == 0.0


def test_closing_piece_only_for_a_jump_at_t_end():
    assert kn.OnOff(1.0, 1.0, 4.0).closing_piece(4.0).start == 4.0
    assert kn.Step(1.0, t_on=4.0).closing_piece(4.0).value(4.0) == 1.0
    assert kn.OnOff(1.0, 1.0, 4.0).closing_piece(5.0) is None
    assert kn.Triangle(1.0, 4.0).closing_piece(3.0) is None  # a kink, not a jump
    assert kn.Cosine(1.0, 1.0).closing_piece(3.0) is None


# -- item 10: validation gaps ------------------------------------------------------------------
@pytest.mark.parametrize("make, name", [
    (lambda: kn.Prony(["1", "2"]), "taus"),
    (lambda: kn.Prony([1.0, 2.0], gamma0="0.3"), "gamma0"),
    (lambda: kn.Prony([1.0, 2.0], gamma0=True), "gamma0"),
    (lambda: kn.Prony([1.0, 2.0], gamma0=np.bool_(False)), "gamma0"),
    (lambda: kn.Prony([True, 2.0]), "taus"),
    (lambda: kn.Prony([1.0, 2.0], gamma0=0.2, gammas=["0.4", "0.4"]), "gammas"),
    (lambda: kn.Prony([1.0, 2.0], modulus="1"), "modulus"),
    (lambda: kn.Prony([1e-200]), "taus"),
    (lambda: kn.Step("1"), "amplitude"),
    (lambda: kn.Step(1.0, t_on=True), "t_on"),
    (lambda: kn.Step(1.0, t_on=5e-324), "t_on"),
    (lambda: kn.OnOff(1.0, 0.0, 1e-300), "t_off"),
    (lambda: kn.Cosine(1.0, 1e200), "omega"),
    (lambda: kn.Cosine(1.0, "1"), "omega"),
    (lambda: kn.Triangle(1.0, 1e-300), "period"),
    (lambda: kn.Scene(kn.device(), PAPER, kn.Step(1.0), t_end=1e-300), "t_end"),
    (lambda: kn.Scene(kn.device(), PAPER, kn.Step(1.0), t_end="80"), "t_end"),
    (lambda: kn.Scene(kn.device(), PAPER, kn.Step(1.0), strain=["linear"]), "strain"),
    (lambda: kn.Network([[0.0], ["1"]], [[0, 1]], [[True], [False]], [1], [1.0]), "positions"),
    (lambda: kn.Network([[0.0], [1.0]], [[0, 1]], [[True], [False]], [1.0], [1.0]), "loaded"),
])
def test_strings_bools_and_unresolvable_times_are_refused(make, name):
    with pytest.raises(ValueError, match=name):
        make()


@pytest.mark.parametrize("rtol", [1.0, 10.0, 1e-16, 1e-20, True, "1e-8"])
def test_rtol_outside_what_doubles_can_deliver_is_refused(rtol):
    scene = kn.Scene(kn.device(), PAPER, kn.Step(1.0), t_end=1.0)
    with pytest.raises(ValueError, match="rtol"):
        kn.solve(scene, rtol=rtol)


def test_smallest_accepted_times_still_run():
    """The bounds are where IDA still works, not a guess: ``t_end``, ``t_on`` and a
    relaxation time at the smallest accepted time solve, and agree with the exact creep
    (the unit of time is arbitrary: a scene scaled by 1e-150 is the same scene)."""
    from kelvinnet.model.checks import MIN_TIME
    c = 10 * MIN_TIME
    spec = kn.Prony(PAPER.taus * c, gamma0=0.25)
    scene = kn.Scene(kn.device(), spec, kn.Step(1.0, t_on=c), t_end=80 * c)
    sol = kn.solve(scene, rtol=1e-9, t_eval=np.array([0.0, 40.0, 80.0]) * c,
                   linsolver="sparse")
    exact = [creep_recovery(PAPER, 1.0, t)[0] for t in (40.0, 80.0)]
    assert sol.response[0] == 0.0
    assert rel_err(sol.response[1:], exact) < 1e-7


# -- item 5: a solve too big for the machine is refused at once -------------------------------
def test_oversized_lattice_is_refused_at_once_naming_the_estimate(monkeypatch):
    """``lattice(1000, 1000)`` used to end in a bare MemoryError from SuperLU after 28 s.
    The threshold is whatever the machine has available (patched here to 16 GiB, so
    the outcome does not depend on the test machine); the refusal names both.  "At
    once" is checked by work, not by the clock: the refusal comes before the scene is
    assembled (an assembly would raise here)."""
    from kelvinnet import assembly
    from kelvinnet.assembly import estimate

    monkeypatch.setattr(estimate, "available_memory", lambda: 16 << 30)
    net = kn.lattice(1000, 1000)
    scene = kn.Scene(net, PAPER, kn.Step(1e-3), t_end=80.0)

    def no_assembly(self, *args, **kwargs):
        raise AssertionError("the scene was assembled before the memory check")

    monkeypatch.setattr(assembly.Assembly, "__init__", no_assembly)
    for method, options in (("ida", {}), ("ida", dict(linsolver="sparse")),
                            ("recursion", dict(dt=1.0)), ("volterra", dict(dt=1.0))):
        with pytest.raises(kn.InsufficientMemory, match=r"needs about [\d.]+ GiB.*16 GiB") as info:
            kn.solve(scene, method=method, **options)
        assert isinstance(info.value, ValueError) and isinstance(info.value, MemoryError)
        assert info.value.available == 16 << 30 and info.value.needed > 16 << 30


def test_memory_threshold_follows_the_available_memory(monkeypatch):
    from kelvinnet.assembly import estimate

    scene = kn.Scene(kn.lattice(10, 10), PAPER, kn.Step(1e-3), t_end=1.0)
    need = estimate.estimate_solve(scene, 401).total
    monkeypatch.setattr(estimate, "available_memory", lambda: need - 1)
    with pytest.raises(kn.InsufficientMemory, match="t_eval"):
        kn.solve(scene, rtol=1e-6)
    fewer = estimate.estimate_solve(scene, 11).total
    assert fewer < need
    kn.solve(scene, rtol=1e-6, t_eval=np.linspace(0.0, 1.0, 11))  # fewer outputs fit
    monkeypatch.setattr(estimate, "available_memory", lambda: need + 1)
    kn.solve(scene, rtol=1e-6)
    monkeypatch.setattr(estimate, "available_memory", lambda: None)  # unknown: no check
    kn.solve(scene, rtol=1e-6)


def test_available_memory_reads_meminfo():
    from kelvinnet.assembly import estimate

    with open("/proc/meminfo") as f:
        line = next(l for l in f if l.startswith("MemAvailable:"))
    avail = estimate.available_memory()
    assert abs(avail - int(line.split()[1]) * 1024) < 0.2 * avail  # it moves between reads


@pytest.mark.parametrize("nx, linsolver, keep", [(40, "auto", "all"), (30, "sparse", "all"),
                                                (150, "auto", "response")])
def test_memory_estimate_bounds_the_measured_peak(nx, linsolver, keep):
    """The estimate is an upper bound of the peak resident memory a solve adds (in a
    fresh process, after a short warm-up solve of the same lattice, which compiles the
    callbacks of its factorization kind (compiling takes memory too) and whose freed memory
    goes back to the system), within 2x; on
    150 x 150 keeping the response only, the peak is the set-up and the integration
    with the constant tangent's compiled sparse L D L^T (44k free displacements: the
    band would be larger), which the estimate counts as that factorization."""
    import subprocess
    import sys

    code = f"""
import numpy as np, kelvinnet as kn
from kelvinnet.assembly.estimate import estimate_solve
def status(key):
    with open("/proc/self/status") as f:
        return next(int(l.split()[1]) * 1024 for l in f if l.startswith(key))
kn.solve(kn.Scene(kn.lattice({nx}, {nx}), kn.Prony.paper(), kn.Step(1e-3), t_end=0.05),
         linsolver={linsolver!r}, rtol=1e-4)  # the same callbacks and factorization kind
import gc; gc.collect()
kn.assembly.memory.release_free_memory()  # what it freed back to the system: the solve
                                          # below allocates afresh, as a first one would
s = kn.Scene(kn.lattice({nx}, {nx}), kn.Prony.paper(), kn.Step(1e-3), t_end=10.0)
with open("/proc/self/clear_refs", "w") as f:
    f.write("5")  # reset the peak (VmHWM) to the current resident size
base = status("VmRSS:")
sol = kn.solve(s, linsolver={linsolver!r}, rtol=1e-6, keep={keep!r})
grew = status("VmHWM:") - base
kept = kn.model.keep.resolve_keep({keep!r}, s.net, np.linspace(0.0, 10.0, 401), 10.0)
print(sol.stats.extra.get("schur_factorization"), grew,
      estimate_solve(s, 401, "ida", {linsolver!r}, kept=kept).total)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, check=True).stdout.split()
    grew, estimate = float(out[-2]), float(out[-1])
    assert grew <= estimate <= 2.0 * max(grew, 1.0), (grew, estimate)
    if nx == 150:
        assert out[-3] == "compiled-cholesky"


# -- item 6: failures that say what is wrong in terms of the model -----------------------------
def test_floating_part_is_refused_at_scene_construction():
    net = kn.Network([[0.0], [1.0], [2.0], [3.0]], [[0, 1], [2, 3]],
                     [[True], [False], [False], [False]], [1], [1.0])
    with pytest.raises(ValueError, match=r"net: 2 node\(s\) .* floating .*nodes 2, 3"):
        kn.Scene(net, PAPER, kn.Step(1.0))
    # the same part held by a prescribed displacement is not floating
    held = kn.Network([[0.0], [1.0], [2.0], [3.0]], [[0, 1], [2, 3]],
                      [[True], [False], [False], [False]], [3], [1.0])
    kn.Scene(held, PAPER, kn.Step(1.0), control="displacement")
    # a lattice whose top half is cut off from the clamped bottom row
    lat = kn.lattice(4, 4)
    keep = ~((lat.positions[lat.links[:, 0], 1] == 1) & (lat.positions[lat.links[:, 1], 1] == 2))
    cut = kn.Network(lat.positions, lat.links[keep], lat.fixed, lat.loaded, lat.direction)
    with pytest.raises(ValueError, match=r"8 node\(s\).*nodes 8, 9, 10, 11, 12, 13, 14, 15"):
        kn.Scene(cut, PAPER, kn.Step(1.0))


def _four_bar(perturb: float) -> kn.Network:
    """A square without its diagonal, bottom nodes clamped: it can sway sideways."""
    X = np.array([[0, 0], [1, 0], [0, 1], [1, 1]], float)
    X += perturb * np.random.default_rng(0).standard_normal(X.shape)
    fixed = np.array([[1, 1], [1, 1], [0, 0], [0, 0]], bool)
    return kn.Network(X, [[0, 2], [1, 3], [2, 3]], fixed, [2, 3], [0.0, 1.0])


def _sheared_grid(strain_noise: float = 0.05) -> kn.Network:
    """A square grid without diagonals (every cell can shear), nodes in general
    position: the tangent's pivots are round-off, not zeros."""
    n = 6
    ix, iy = (v.ravel() for v in np.meshgrid(np.arange(n), np.arange(n)))
    X = np.c_[ix, iy] + strain_noise * np.random.default_rng(1).standard_normal((n * n, 2))
    node = ix + n * iy
    links = np.r_[np.c_[node[ix < n - 1], node[ix < n - 1] + 1],
                  np.c_[node[iy < n - 1], node[iy < n - 1] + n]]
    fixed = np.zeros((n * n, 2), bool)
    fixed[iy == 0] = True
    return kn.Network(X, links, fixed, node[iy == n - 1], [0.0, 1.0])


@pytest.mark.parametrize("net", [_four_bar(0.0), _four_bar(0.1), _sheared_grid()],
                         ids=["four-bar", "four-bar-general", "sheared-grid"])
@pytest.mark.parametrize("method, options", METHODS, ids=lambda v: str(v))
def test_mechanism_is_a_singular_solver_error_naming_the_motion(net, method, options):
    scene = kn.Scene(net, PAPER, kn.Step(1e-3), t_end=1.0)
    with pytest.raises(kn.SolverError, match=r"singular tangent stiffness at t=0 .*mechanism"
                                             r".*free degree\(s\) of freedom: node \d+ x") as info:
        kn.solve(scene, method=method, **options)
    assert info.value.reason is kn.FailureReason.SINGULAR
    assert info.value.t == 0.0


def test_weakest_motion_is_the_sway_of_the_four_bar():
    """The hint is the mechanism itself: both top nodes move along x together."""
    from kelvinnet.assembly import Assembly
    from kelvinnet.assembly.factor import MECHANISM_RATIO, weakest_motion
    from kelvinnet.solvers.newton import stiffness

    asm = Assembly(kn.Scene(_four_bar(0.0), PAPER, kn.Step(1e-3), t_end=1.0))
    K = stiffness(asm, np.zeros(asm.n_free), np.zeros((asm.n_links, asm.N)), 0.0)
    ratio, v = weakest_motion(K)
    assert ratio < MECHANISM_RATIO
    # free dofs: node 2 x, y and node 3 x, y; the sway is x only, equal at both nodes
    np.testing.assert_allclose(np.abs(v), [1.0, 0.0, 1.0, 0.0], atol=1e-6)
    # a well-posed network is far from that threshold
    good = Assembly(kn.Scene(kn.chain(2000), PAPER, kn.Step(1e-3), t_end=1.0))
    K = stiffness(good, np.zeros(good.n_free), np.zeros((good.n_links, good.N)), 0.0)
    assert weakest_motion(K)[0] > 1e3 * MECHANISM_RATIO


@pytest.mark.parametrize("W, function", [
    ("K*e**2/2 + Abs(e)**3", "Abs"),
    ("K*e**2/2 + Heaviside(e)*e**3", "Heaviside"),
    ("K*e**2/2 + f(e)", "f"),
])
def test_energy_without_numerical_code_is_refused_naming_the_function(W, function):
    import sympy as sp

    from kelvinnet.model.elastic import E, K

    expr = sp.sympify(W, locals={"e": E, "K": K, "f": sp.Function("f")})
    with pytest.raises(ValueError, match=rf"energy 'mine': .*W uses .*{function}"):
        kn.Energy(expr, name="mine")
    with pytest.raises(ValueError, match=rf"energy 'user': .*{function}"):
        kn.Scene(kn.device(), PAPER, kn.Step(1e-3), energy=expr)
    # a smooth stand-in for the kink is accepted and solves
    smooth = K * E**2 / 2 + sp.Piecewise((E**3, E > 0), (0, True))
    kn.solve(kn.Scene(kn.device(), PAPER, kn.Step(1e-3), energy=smooth, t_end=1.0), rtol=1e-6)
