"""The generated sparse Jacobian against central finite differences of the residual."""

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly

from references import assert_jacobian_matches_fd

SPEC = kn.Prony([0.7, 9.0, 120.0], gamma0=0.2, gammas=[0.3, 0.25, 0.25], modulus=1.7)
NETS = {"device": kn.device, "chain": lambda: kn.chain(3), "lattice": lambda: kn.lattice(4, 3)}
ENERGIES = {"quadratic": "quadratic", "fung": kn.Fung(b=6.0)}


@pytest.mark.parametrize("net", sorted(NETS))
@pytest.mark.parametrize("energy", sorted(ENERGIES))
@pytest.mark.parametrize("strain", ["linear", "green", "stretch"])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_jacobian_matches_finite_differences(net, energy, strain, control):
    scene = kn.Scene(NETS[net](), SPEC, kn.Step(0.05), strain=strain,
                     energy=ENERGIES[energy], control=control, t_end=1.0)
    asm = Assembly(scene)
    rng = np.random.default_rng(abs(hash((net, energy, strain, control))) % 2**32)
    for _ in range(2):
        y = np.concatenate([0.05 * rng.standard_normal(asm.n_free),
                            0.02 * rng.standard_normal(asm.n_links * asm.N)])
        yp = rng.standard_normal(asm.n_y)
        cj, value = 10 ** rng.uniform(-2, 3), 0.03 * rng.standard_normal()
        assert_jacobian_matches_fd(asm, y, yp, cj, value)


def test_sparsity_is_csc_int32():
    asm = Assembly(kn.Scene(kn.lattice(3, 3), SPEC, kn.Step(0.1), strain="green"))
    assert asm.sparsity.indices.dtype == np.int32 and asm.sparsity.indptr.dtype == np.int32
    assert asm.sparsity.has_sorted_indices


def test_scene_carries_only_what_it_needs():
    elastic = kn.Prony([], gamma0=1.0)
    asm = Assembly(kn.Scene(kn.lattice(3, 3), elastic, kn.Step(0.1)))
    assert asm.N == 0 and asm.n_y == asm.n_free
    one_d = Assembly(kn.Scene(kn.device(), SPEC, kn.Step(0.1)))
    assert one_d.dim == 1 and one_d.n_y == 1 + 3
    linear = kn.Scene(kn.lattice(3, 3), SPEC, kn.Step(0.1), strain="linear")
    green = kn.Scene(kn.lattice(3, 3), SPEC, kn.Step(0.1), strain="green")
    linear, green = Assembly(linear).kernels, Assembly(green).kernels
    assert linear.constant_stiffness and not green.constant_stiffness
    # no geometric stiffness for linear strain: d2e/dd2 vanishes identically
    ex = linear.expressions
    import sympy as sp
    assert all(sp.diff(g, di) == 0 for g in ex.strain_dd for di in ex.d)


@pytest.mark.parametrize("strain,energy", [("linear", "fung"), ("green", "fung"),
                                           ("stretch", "fung"), ("linear", "quadratic")])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_schur_elimination_inverts_the_newton_matrix(strain, energy, control):
    """The Krylov path's preconditioner solves J z = r exactly (J from the CSC path).
    Linear strain with the quadratic energy takes the factorize-once path
    (S(cj) a multiple of K_xx); the others refactorize at every setup."""
    from kelvinnet.solvers.schur import SchurPreconditioner
    law = kn.Fung(4.0) if energy == "fung" else kn.Quadratic()
    scene = kn.Scene(kn.lattice(4, 3), SPEC, kn.Step(0.05), strain=strain,
                     energy=law, control=control, t_end=1.0)
    asm = Assembly(scene)
    assert (SchurPreconditioner(asm)._fixed_ratio is not None) == (energy == "quadratic")
    rng = np.random.default_rng(7)
    y = np.concatenate([0.05 * rng.standard_normal(asm.n_free),
                        0.02 * rng.standard_normal(asm.n_links * asm.N)])
    for cj in (1e-3, 1.0, 1e4):
        pre = SchurPreconditioner(asm)
        pre.setup(y, cj, 0.02)
        r = rng.standard_normal(asm.n_y)
        z = np.empty_like(r)
        pre.solve(r, z)
        J = asm.jacobian(y, cj, 0.02)
        assert np.linalg.norm(J @ z - r) <= 1e-10 * np.linalg.norm(r) * np.linalg.norm(J.toarray(), 2)


@pytest.mark.skipif(np.finfo(np.longdouble).eps > 1e-18,
                    reason="needs an extended-precision long double for the reference")
def test_residual_rounding_does_not_grow_with_the_lattice():
    """At long-term creep displacements (20x the instantaneous ones, so nodal
    displacements are large next to link elongations) the residual stays within a few
    eps of sigma of a long-double evaluation that takes differences first.  The
    one-product form ``J0 y`` failed this by 30 eps sigma on this lattice, and its noise
    made IDA's steps collapse on the stiff scene S1 at rtol 1e-12."""
    from kelvinnet.solvers.common import linear_response
    spec = kn.Prony([1e-6, 1.0, 1e6], gamma0=0.05, gammas=[0.3, 0.3, 0.35], modulus=1.0)
    asm = Assembly(kn.Scene(kn.lattice(20, 20), spec, kn.Step(0.01), t_end=1.0))
    u = linear_response(asm, 0.01) / 0.05
    x = u[asm.free_dofs]
    L = np.longdouble
    U = np.zeros(asm.n_nodes * asm.dim, dtype=L)
    U[asm.free_dofs] = x.astype(L)
    Un = U.reshape(asm.n_nodes, asm.dim)
    D = np.stack(asm.D, axis=1).astype(L)
    length = np.sqrt((D * D).sum(axis=1))
    n = D / length[:, None]
    sigma = L(spec.modulus) * (n * (Un[asm.b] - Un[asm.a])).sum(axis=1) / length
    Q = (sigma.astype(float)[:, None] * asm.gammas)     # arms at their long-term values
    r = (sigma - Q.astype(L).sum(axis=1))[:, None] * n / length[:, None]
    F = np.zeros_like(Un)
    np.add.at(F, asm.b, r)
    np.add.at(F, asm.a, -r)
    ref = np.concatenate([F.reshape(-1)[asm.free_dofs] - L(0.01) * asm.force_vector.astype(L),
                          (Q.astype(L) - asm.gammas.astype(L) * sigma[:, None]).reshape(-1)])
    y = np.concatenate([x, Q.reshape(-1)])
    out = np.empty(asm.n_y)
    asm.residual(y, np.zeros(asm.n_y), 0.01, out)
    eps_sigma = np.finfo(float).eps * float(np.max(np.abs(sigma)))
    assert np.max(np.abs(out - ref.astype(float))) <= 4 * eps_sigma


@pytest.mark.parametrize("control", ["force", "displacement"])
def test_affine_krylov_path_is_exact_at_every_cj(control):
    """Affine links: the preconditioner solves J(cj) z = r (J from the CSC path) at
    cj other than its setup's, which is what lets GMRES's product-then-solve be
    answered as the identity; that pass-through is taken only for the solve right
    after a product and only on the product's own output."""
    from kelvinnet.solvers.ida import _PieceClock, _linear_solver_options
    scene = kn.Scene(kn.lattice(4, 3), SPEC, kn.Step(0.05), strain="linear",
                     control=control, t_end=1.0)
    asm = Assembly(scene)
    options, pre = _linear_solver_options(asm, "schur", _PieceClock(scene.load.pieces(1.0)[0]))
    assert pre.exact_for_any_cj and "jactimes" in options
    assert options["precond"].setupfn is None  # the solve takes each cj as it comes
    jtimes, psolve = options["jactimes"].solvefn, options["precond"].solvefn
    rng = np.random.default_rng(11)
    y = rng.standard_normal(asm.n_y)
    for cj in (3.0, 0.07, 250.0):
        J = asm.jacobian(y, cj, 0.05)
        J_norm = np.linalg.norm(J.toarray(), 2)
        v, r = rng.standard_normal(asm.n_y), rng.standard_normal(asm.n_y)
        z = np.empty(asm.n_y)
        psolve(0.0, y, y, y, r, z, cj, 0.0)
        assert np.linalg.norm(J @ z - r) <= 1e-10 * np.linalg.norm(r) * J_norm
        # GMRES's product and the solve on its output: P^-1 J v = v, passed through
        before = pre.identity_products
        Jv = np.empty(asm.n_y)
        jtimes(0.0, y, y, y, v, Jv, cj)
        psolve(0.0, y, y, y, Jv.copy(), z, cj, 0.0)
        assert pre.identity_products == before + 1 and np.array_equal(z, v)
        # the same vector again, no longer right after a product: solved
        psolve(0.0, y, y, y, v, z, cj, 0.0)
        assert np.linalg.norm(J @ z - v) <= 1e-10 * np.linalg.norm(v) * J_norm
        # right after a product but on another vector (b - A x): solved
        jtimes(0.0, y, y, y, v, Jv, cj)
        psolve(0.0, y, y, y, r - Jv, z, cj, 0.0)
        assert pre.identity_products == before + 1
        assert np.linalg.norm(J @ z - (r - v)) <= 1e-10 * np.linalg.norm(r - v) * J_norm


@pytest.mark.parametrize("strain", ["linear", "green", "stretch"])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_fields_match_a_pointwise_evaluation(strain, control):
    """``Assembly.fields`` (vectorized over output times, sparse gathers, the fused
    strain-stress kernel) against one time at a time from the residual kernel, the
    strain kernel and the nodal reaction summed link by link."""
    scene = kn.Scene(kn.lattice(4, 3), SPEC, kn.Step(0.05), strain=strain, control=control,
                     energy=kn.Fung(b=6.0), t_end=1.0)
    asm = Assembly(scene)
    rng = np.random.default_rng(5)
    Y = 0.02 * rng.standard_normal((4, asm.n_y))
    values = 0.03 * rng.standard_normal(4)
    out = asm.fields(Y, values)
    net = scene.net
    for k in range(Y.shape[0]):
        u = asm.displacements(Y[k], values[k]).reshape(net.n_nodes, net.dim)
        S = Y[k, asm.n_free:].reshape(asm.n_links, asm.N).sum(axis=1)
        reaction = np.zeros_like(u)
        for j, (a, b) in enumerate(net.links):
            args = [*(u[b] - u[a]), *(net.positions[b] - net.positions[a]), S[j]]
            sigma, *force = (float(np.asarray(v)) for v in asm.kernels.residual(*args))
            (e,) = (float(np.asarray(v)) for v in asm.kernels.strain(*args))
            assert out["strain"][k, j] == pytest.approx(e, rel=1e-12, abs=1e-15)
            assert out["stress"][k, j] == pytest.approx(sigma - S[j], rel=1e-12, abs=1e-15)
            reaction[b] += force
            reaction[a] -= force
        np.testing.assert_allclose(out["displacement"][k], u, rtol=0, atol=0)
        if control == "force":
            expect = np.mean(u[net.loaded] @ net.direction)
        else:
            expect = np.sum(reaction[net.loaded] @ net.direction)
        assert out["response"][k] == pytest.approx(expect, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("net", sorted(NETS))
@pytest.mark.parametrize("energy", sorted(ENERGIES))
@pytest.mark.parametrize("strain", ["linear", "green", "stretch"])
@pytest.mark.parametrize("control", ["force", "displacement"])
def test_compiled_residual_matches_the_numpy_kernels(net, energy, strain, control):
    """The compiled link loop (printed from the sympy expressions) against the
    lambdified numpy kernels with sparse scatters, on random states; and the
    equilibrium residual with an arbitrary number of columns of ``Q``."""
    scene = kn.Scene(NETS[net](), SPEC, kn.Step(0.05), strain=strain, energy=ENERGIES[energy],
                     control=control, t_end=1.0)
    asm = Assembly(scene)
    rng = np.random.default_rng(11)
    fast, slow = np.empty(asm.n_y), np.empty(asm.n_y)
    for _ in range(3):
        y, yp = 0.05 * rng.standard_normal(asm.n_y), rng.standard_normal(asm.n_y)
        value = float(0.05 * rng.standard_normal())
        asm.residual(y, yp, value, fast)
        asm.residual_numpy(y, yp, value, slow)
        assert np.max(np.abs(fast - slow)) <= 1e-14 * max(1.0, np.max(np.abs(slow)))
        x, Q = y[: asm.n_free], rng.standard_normal((asm.n_links, 2))
        _, *force = asm.kernels.residual(*asm.link_args(
            asm.displacements(np.concatenate([x, Q.reshape(-1)]), value), Q))
        expect = asm.scatter_free @ np.column_stack(force).reshape(-1)
        if control == "force":
            expect -= value * asm.force_vector
        got = asm.equilibrium_residual(x, Q, value)
        assert got.shape == expect.shape == (asm.n_free,)
        if asm.n_free:  # a displacement-controlled device has no free displacement
            assert np.max(np.abs(got - expect)) <= 1e-14 * max(1.0, np.max(np.abs(expect)))
