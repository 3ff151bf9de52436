"""The compiled output-fields loop against a link-by-link evaluation.

The loop (printed from the sympy expressions) computes what depends on a link's geometry
once per link and each link's nodal force only where its reaction weight is not zero.
The reference here evaluates every link at every time on its own: the strain from its
closed form (linear ``D.d / |D|^2``, Green ``(|D + d|^2 - |D|^2) / (2 |D|^2)``), the
stress and the force from the numpy kernels, and the reaction summed over links.
"""

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import Assembly

SPEC = kn.Prony([0.5, 5.0], gamma0=0.4, gammas=[0.35, 0.25])
SOFT = kn.Prony([2.0], gamma0=0.5, gammas=[0.5])


def _scene(dim, strain, materials, control="displacement"):
    net = kn.lattice(4, 3) if dim == 2 else kn.lattice3d(3, 2, 2)
    spec, energy = SPEC, kn.Fung(b=6.0)
    if materials == 2:
        mid = net.positions[net.links].mean(axis=1)[:, 0]
        left = mid < 0.5 * (net.positions[:, 0].min() + net.positions[:, 0].max())
        spec = [(np.flatnonzero(left), kn.Material(SPEC, modulus=1.0, energy=energy)),
                (np.flatnonzero(~left), kn.Material(SOFT, modulus=3.0))]
        energy = None
    return kn.Scene(net, spec, kn.Step(0.05), strain=strain, energy=energy,
                    control=control, t_end=1.0)


def _strain(strain, d, D):
    DD = D @ D
    if strain == "linear":
        return D @ d / DD
    return ((D + d) @ (D + d) - DD) / (2.0 * DD)


@pytest.mark.parametrize("materials", [1, 2])
@pytest.mark.parametrize("strain", ["linear", "green"])
@pytest.mark.parametrize("dim", [2, 3])
def test_fields_loop_matches_links_one_by_one(dim, strain, materials):
    """Strain, stress and a reaction with weights zero on about half the links and
    nonzero (of both signs, on one axis or several) on the others, at several times."""
    scene = _scene(dim, strain, materials)
    asm = Assembly(scene)
    net = scene.net
    rng = np.random.default_rng(17)
    n_t = 5
    Y = 0.03 * rng.standard_normal((n_t, asm.n_y))
    values = 0.02 * rng.standard_normal(n_t)
    U = np.stack([asm.displacements(Y[t], values[t]) for t in range(n_t)])
    S = np.ascontiguousarray(asm.state_sums(Y))
    weights = rng.standard_normal((dim, asm.n_links))
    weights[:, rng.random(asm.n_links) < 0.5] = 0.0
    weights[1:, rng.random(asm.n_links) < 0.3] = 0.0  # the first axis only
    weights[:1, rng.random(asm.n_links) < 0.3] = 0.0  # the other axes only
    assert 0 < np.count_nonzero(np.any(weights != 0.0, axis=0)) < asm.n_links
    strain_out, stress_out = np.empty((n_t, asm.n_links)), np.empty((n_t, asm.n_links))
    reaction = np.empty(n_t)
    everything = np.arange(asm.n_links)
    asm.link_fields_subset(everything, U, S, asm.a, asm.b, np.ascontiguousarray(weights),
                           strain_out, stress_out, reaction)
    for t in range(n_t):
        u = U[t].reshape(net.n_nodes, dim)
        expect_reaction = 0.0
        for j, (a, b) in enumerate(net.links):
            d, D = u[b] - u[a], net.positions[b] - net.positions[a]
            sigma, *force = (float(np.asarray(v).reshape(-1)[0]) for v in
                             asm.residual_on(np.array([j]), *(np.array([v]) for v in d),
                                             *(np.array([v]) for v in D), np.array([S[t, j]])))
            assert strain_out[t, j] == pytest.approx(_strain(strain, d, D), rel=1e-12,
                                                     abs=1e-15)
            assert stress_out[t, j] == pytest.approx(sigma - S[t, j], rel=1e-12, abs=1e-15)
            expect_reaction += np.dot(force, weights[:, j])
        assert reaction[t] == pytest.approx(expect_reaction, rel=1e-12, abs=1e-15)
        assert reaction[t] != 0.0


@pytest.mark.parametrize("strain", ["linear", "green"])
@pytest.mark.parametrize("dim", [2, 3])
def test_displacement_controlled_response_is_the_loaded_nodes_reaction(dim, strain):
    """``Assembly.fields``' response under displacement control (the loop's reaction
    with the scene's weights, zero on every link away from the loaded nodes) against
    the link forces summed onto the loaded nodes one link at a time."""
    scene = _scene(dim, strain, 1)
    asm = Assembly(scene)
    net = scene.net
    assert np.count_nonzero(np.any(asm._reaction_weights != 0.0, axis=0)) < asm.n_links
    rng = np.random.default_rng(3)
    Y = 0.03 * rng.standard_normal((4, asm.n_y))
    values = 0.02 * rng.standard_normal(4)
    out = asm.fields(Y, values)
    for t in range(Y.shape[0]):
        u = asm.displacements(Y[t], values[t]).reshape(net.n_nodes, dim)
        S = Y[t, asm.n_free:].reshape(asm.n_links, asm.N).sum(axis=1)
        nodal = np.zeros_like(u)
        for j, (a, b) in enumerate(net.links):
            _, *force = (float(np.asarray(v)) for v in asm.kernels.residual(
                *(u[b] - u[a]), *(net.positions[b] - net.positions[a]), S[j]))
            nodal[b] += force
            nodal[a] -= force
        expect = np.sum(nodal[net.loaded] @ net.direction)
        assert out["response"][t] == pytest.approx(expect, rel=1e-12, abs=1e-15)


@pytest.mark.parametrize("runs_max", [0, 64])
@pytest.mark.parametrize("dim", [2, 3])
def test_fields_displacement_is_the_state_row_by_row(dim, runs_max, monkeypatch):
    """The full displacements of ``Assembly.fields`` (the free ones placed by slices of
    consecutive dofs, or through the index array when the free dofs come in too many
    runs) equal :meth:`Assembly.displacements` of each row, bit for bit."""
    from kelvinnet.assembly import system
    monkeypatch.setattr(system, "FREE_RUNS_MAX", runs_max)
    asm = Assembly(_scene(dim, "green", 1, control="force"))
    assert (asm._free_runs is None) == (runs_max == 0)
    rng = np.random.default_rng(8)
    Y = rng.standard_normal((3, asm.n_y))
    values = rng.standard_normal(3)
    out = asm.fields(Y, values)["displacement"].reshape(3, -1)
    for t in range(3):
        np.testing.assert_array_equal(out[t], asm.displacements(Y[t], values[t]))


@pytest.mark.parametrize("control", ["force", "displacement"])
@pytest.mark.parametrize("materials", [1, 2])
@pytest.mark.parametrize("strain", ["linear", "green"])
@pytest.mark.parametrize("dim", [2, 3])
def test_reactions_are_the_link_forces_summed_onto_the_held_dofs(dim, strain, materials,
                                                                  control):
    """``Assembly.fields``' reactions (added in the fields loop) against each link's
    force from the numpy kernels, summed onto its ends one link at a time and read at
    the clamped and prescribed dofs."""
    scene = _scene(dim, strain, materials, control=control)
    asm = Assembly(scene)
    net = scene.net
    rng = np.random.default_rng(5)
    Y = 0.03 * rng.standard_normal((4, asm.n_y))
    values = 0.02 * rng.standard_normal(4)
    out = asm.fields(Y, values)
    node, axis = out["reaction_dofs"].T
    assert out["reactions"].shape == (4, node.size) and node.size > 0
    for t in range(Y.shape[0]):
        u = asm.displacements(Y[t], values[t]).reshape(net.n_nodes, dim)
        S = asm.state_sums(Y[t][None])[0]
        nodal = np.zeros_like(u)
        for j, (a, b) in enumerate(net.links):
            _, *force = (float(np.asarray(v).reshape(-1)[0]) for v in asm.residual_on(
                np.array([j]), *(np.array([v]) for v in u[b] - u[a]),
                *(np.array([v]) for v in net.positions[b] - net.positions[a]),
                np.array([S[j]])))
            nodal[b] += force
            nodal[a] -= force
        expect = nodal[node, axis]
        scale = np.max(np.abs(expect))
        assert scale > 0
        np.testing.assert_allclose(out["reactions"][t], expect, rtol=1e-12, atol=1e-13 * scale)
