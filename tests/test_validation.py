"""Bad input is refused with a ValueError naming the parameter, before any solve;
a solver failure names the time reached and the cause."""

import numpy as np
import pytest
import sympy as sp

import kelvinnet as kn
from plain_load import PlainCosine
from kelvinnet.model.elastic import E, K

PAPER = kn.Prony.paper()


def scene(**kw):
    args = dict(net=kn.device(), spec=PAPER, load=kn.OnOff(1.0, 0.0, 40.0), t_end=80.0)
    args.update(kw)
    return kn.Scene(**args)


@pytest.mark.parametrize("kwargs, name", [
    (dict(taus=[1.0, -2.0]), "taus"),
    (dict(taus=[0.0, 2.0]), "taus"),
    (dict(taus=[1.0, np.nan]), "taus"),
    (dict(taus=[1.0, np.inf]), "taus"),
    (dict(taus=[2.0, 2.0]), "taus"),
    (dict(taus=[3.0, 1.0, 3.0]), "taus must be distinct"),
    (dict(taus=[1.0], gamma0=1.5), "gamma0"),
    (dict(taus=[1.0], gamma0=-0.1), "gamma0"),
    (dict(taus=[1.0, 2.0], gammas=[-0.1, 0.85]), "gammas"),
    (dict(taus=[1.0, 2.0], gammas=[0.3, 0.3]), "gamma0 + sum(gammas)"),
    (dict(taus=[1.0], modulus=0.0), "modulus"),
])
def test_bad_spectrum(kwargs, name):
    with pytest.raises(ValueError, match=name.replace("(", r"\(").replace(")", r"\)").replace("+", r"\+")):
        kn.Prony(**kwargs)


@pytest.mark.parametrize("make, name", [
    (lambda: kn.Step(np.nan), "amplitude"),
    (lambda: kn.Step(np.inf), "amplitude"),
    (lambda: kn.OnOff(np.nan, 0, 1), "amplitude"),
    (lambda: kn.Cosine(-np.inf, 1.0), "amplitude"),
    (lambda: kn.OnOff(1.0, 2.0, 1.0), "t_off"),
    (lambda: kn.Step(1.0, t_on=-1.0), "t_on"),
    (lambda: kn.Cosine(1.0, 0.0), "omega"),
    (lambda: kn.Triangle(0.0, 1.0), "slope"),
    (lambda: kn.Triangle(1.0, -1.0), "period"),
])
def test_bad_load(make, name):
    with pytest.raises(ValueError, match=name):
        make()


@pytest.mark.parametrize("nx, ny, name", [(1, 5, "nx"), (5, 1, "ny"), (0, 0, "nx"), (2.5, 3, "nx")])
def test_bad_lattice(nx, ny, name):
    with pytest.raises(ValueError, match=name):
        kn.lattice(nx, ny)


def test_bad_network():
    X = np.array([[0.0], [1.0], [2.0]])
    with pytest.raises(ValueError, match="no clamped node"):
        kn.Network(X, [[0, 1], [1, 2]], np.zeros((3, 1), bool), [2], [1.0])
    fixed = np.array([[True], [False], [False]])
    with pytest.raises(ValueError, match="no link"):
        kn.Network(X, [[0, 1]], fixed, [1], [1.0])


@pytest.mark.parametrize("kwargs, name", [
    (dict(t_end=0.0), "t_end"),
    (dict(t_end=-1.0), "t_end"),
    (dict(t_end=np.nan), "t_end"),
    (dict(strain="cubic"), "strain"),
    (dict(energy="neo-hookean"), "energy"),
    (dict(control="velocity"), "control"),
    (dict(energy=sp.Integer(3) * E**2), "modulus"),  # W''(0) = 6 != K~ = 1
    (dict(energy=K * E**2 / 2 + sp.Symbol("c") * E**3), "symbols"),
])
def test_bad_scene(kwargs, name):
    with pytest.raises(ValueError, match=name):
        scene(**kwargs)


@pytest.mark.parametrize("kwargs, name", [
    (dict(method="rk4"), "method"),
    (dict(rtol=0.0), "rtol"),
    (dict(rtol=-1e-6), "rtol"),
    (dict(atol=-1.0), "atol"),
    (dict(t_eval=[0.0, 2.0, 1.0]), "t_eval"),
    (dict(t_eval=[0.0, 81.0]), "t_eval"),
    (dict(t_eval=[-1.0, 1.0]), "t_eval"),
    (dict(t_eval=[0.0, np.nan]), "t_eval"),
])
def test_bad_solve_arguments(kwargs, name):
    with pytest.raises(ValueError, match=name):
        kn.solve(scene(), **kwargs)


@pytest.mark.parametrize("linsolver", ["auto", "embedded", "schur", "sparse"])
def test_solver_failure_names_time_and_cause(linsolver):
    """A softening law ``sigma_e = K (e - e^3)`` peaks at ``e = 1/sqrt(3)``: creep under
    constant force drives the elastic stress ``F + sum Q`` past that peak, where the
    equilibrium ceases to exist and no integrator can continue.  The embedded driver
    says the displacement system stopped being positive definite there; "auto" then
    reruns on the whole-system path, which fails at the limit point in its own way."""
    soft = kn.Energy(K * (E**2 / 2 - E**4 / 4), name="softening")
    s = kn.Scene(kn.device(), PAPER, kn.Step(0.3), energy=soft, t_end=80.0)
    with pytest.raises(kn.SolverError, match=r"IDA (failed|stalled) at t=") as info:
        kn.solve(s, rtol=1e-8, linsolver=linsolver)
    if linsolver == "embedded":
        assert "no longer positive definite" in str(info.value)
        assert info.value.reason is kn.FailureReason.NOT_POSITIVE_DEFINITE
    else:  # the limit point: step size underflow, or IDA's own failure codes
        assert info.value.reason in (kn.FailureReason.STALL, kn.FailureReason.ERROR_TEST,
                                     kn.FailureReason.NEWTON)
    # the limit point is reached after the creep has started, not at t = 0
    assert 0.0 < info.value.t < 80.0


def test_step_counter_agrees_with_one_step_mode():
    """``stats.steps`` (counted from the residual's attempt times in normal mode)
    against an independent count: IDA driven step by step in one-step mode with tstop."""
    import warnings

    import sksundae as sun

    from kelvinnet.assembly import Assembly
    from kelvinnet.solvers.ida import _consistent_rates, _first_step
    from kelvinnet.solvers.newton import equilibrium

    s = kn.Scene(kn.device(), PAPER, kn.Step(1.0), t_end=80.0)
    sol = kn.solve(s, rtol=1e-8, t_eval=np.linspace(0.0, 80.0, 9), linsolver="sparse")
    asm = Assembly(s)
    (piece,) = s.load.pieces(s.t_end)
    Q = np.zeros((asm.n_links, asm.N))
    x = equilibrium(asm, np.zeros(asm.n_free), Q, 1.0, 0.0)
    y0 = np.concatenate([x, Q.ravel()])
    yp0 = _consistent_rates(asm, x, Q, piece, 0.0)
    # the package's own scaling for this scene: u ~ 1, Q_n ~ gamma_n
    atol = 1e-8 * np.r_[1.0, asm.gammas]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        ida = sun.ida.IDA(lambda t, y, yp, r: asm.residual(y, yp, 1.0, r),
                          jacfn=lambda t, y, yp, r, cj, JJ: JJ.__setitem__(slice(None), asm.jacobian_data(y, cj, 1.0)),
                          linsolver="sparse", sparsity=asm.sparsity, rtol=1e-8, atol=atol,
                          first_step=_first_step(asm, y0, yp0, piece, 1e-8, atol),
                          algebraic_idx=[0], max_num_steps=100000)
    ida.init_step(0.0, y0, yp0)
    steps, t = 0, 0.0
    while t < 80.0:
        r = ida.step(80.0, method="onestep", tstop=80.0)
        assert r.success
        steps, t = steps + 1, float(r.t)
    # normal mode may take one step past t_end and interpolate back
    print(f"steps: counter {sol.stats.steps}, one-step mode {steps}")
    assert abs(sol.stats.steps - steps) <= 1, (sol.stats.steps, steps)


def test_linsolver_choice_is_validated_and_recorded():
    with pytest.raises(ValueError, match="linsolver"):
        kn.solve(scene(), linsolver="lu")
    with pytest.raises(ValueError, match="option"):
        kn.solve(scene(), dt=0.1)  # dt belongs to fixed-step methods, not to IDA
    def chosen(**kw):
        return kn.solve(scene(**kw), rtol=1e-6, t_eval=[0.0, 1.0]).stats.extra["linsolver"]

    # affine load pieces: the embedded driver, whatever the size and link law
    assert chosen() == "embedded"
    assert chosen(strain="green") == "embedded"
    assert chosen(net=kn.lattice(8, 8), load=kn.Step(1e-3), t_end=1.0) == "embedded"
    assert chosen(net=kn.lattice(8, 8), load=kn.Step(1e-3), strain="green", t_end=1.0) == "embedded"
    # every formula of kelvinnet.model.loads, a cosine included
    assert chosen(load=kn.Cosine(1.0, 1.0)) == "embedded"
    # non-affine links off the band: the setup callback refactorizes the sparse L D L^T
    assert chosen(net=kn.lattice(60, 60), load=kn.Step(1e-3), strain="green", t_end=1.0) == "embedded"
    # a load the compiled callbacks cannot evaluate: by size, as before
    assert chosen(load=PlainCosine(1.0, 1.0)) == "sparse"
    assert chosen(net=kn.lattice(8, 8), load=PlainCosine(1e-3, 1.0), t_end=1.0) == "schur"


@pytest.mark.parametrize("kw, why", [
    (dict(load=PlainCosine(1.0, 1.0)), "load piece from t=0 has a formula"),
])
def test_embedded_driver_refuses_what_it_cannot_run(kw, why):
    with pytest.raises(ValueError, match=f"linsolver 'embedded' cannot run this scene: .*{why}"):
        kn.solve(scene(**kw), rtol=1e-6, t_eval=[0.0, 1.0], linsolver="embedded")


def test_embedded_driver_failure_names_time_and_cause(monkeypatch):
    """IDA's own failure (here its step limit, cut to 20 steps per output) becomes a
    SolverError naming the global time reached and IDA's flag, from the second piece."""
    import kelvinnet.solvers.ida as ida
    monkeypatch.setattr(ida, "MAX_NUM_STEPS", 20)
    with pytest.raises(kn.SolverError, match=r"IDA failed at t=.*IDA_TOO_MUCH_WORK") as info:
        kn.solve(scene(), rtol=1e-10, t_eval=[0.0, 80.0], linsolver="embedded")
    assert 0.0 < info.value.t < 40.0
    assert info.value.reason is kn.FailureReason.STEP_LIMIT


def test_a_network_does_not_freeze_the_callers_arrays():
    """The network keeps read-only copies; the caller's own arrays stay writable."""
    import numpy as np
    X = np.array([[0.0], [1.0]])
    fixed = np.array([[True], [False]])
    net = kn.Network(X, np.array([[0, 1]]), fixed, np.array([1]), np.array([1.0]))
    fixed[1, 0] = True  # must not raise, and must not change the network
    X[1, 0] = 5.0
    assert not net.fixed[1, 0] and net.positions[1, 0] == 1.0
    assert not net.fixed.flags.writeable
