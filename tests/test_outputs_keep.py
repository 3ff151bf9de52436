"""``keep=`` of kn.solve: what a solve stores and what its Solution holds.

Every kept field is computed by the same operations as in the full solve, so each
choice is compared with the full solve's fields for exact equality, on every method
and IDA path (the embedded driver's compiled output loop included).  Fields that were
not kept are absent (``None``), exports write what exists, and a bad ``keep`` is a
``ValueError`` naming it before any work starts.
"""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.assembly import estimate
from kelvinnet.solve import METHODS

T = np.linspace(0.0, 80.0, 41)
SPEC = kn.Prony.paper()


def _scene(control="force", spec=SPEC, strain="linear", load=None):
    amp = 1e-3 if control == "force" else 1e-2
    return kn.Scene(kn.lattice(6, 5), spec, load or kn.OnOff(amp, 0.0, 40.0), strain=strain,
                    control=control, t_end=80.0)


# (method, options): every method and every IDA path
RUNS = {
    "embedded": ("ida", dict(linsolver="embedded")),
    "schur": ("ida", dict(linsolver="schur")),
    "sparse": ("ida", dict(linsolver="sparse")),
    "volterra": ("volterra", dict(dt=2.0)),
    "recursion": ("recursion", dict(dt=2.0)),
    "reduced": ("reduced", dict(integrator="RK45")),
}

NODES, LINKS = [3, 7, 29], [0, 5, 9, 40]
TIMES = T[[0, 5, 20, 21, 40]]  # 40.0 (index 20) is the breakpoint: the right limit


def _solve(scene, name, keep="all", t_eval=T):
    method, options = RUNS[name]
    return kn.solve(scene, method, rtol=1e-8, t_eval=t_eval, keep=keep, **options)


def _assert_kept_equal(full, part, times, nodes, links):
    np.testing.assert_array_equal(part.response, full.response)
    np.testing.assert_array_equal(part.load, full.load)
    np.testing.assert_array_equal(part.t, full.t)
    if nodes is None:
        assert part.displacement is None
    else:
        np.testing.assert_array_equal(part.displacement, full.displacement[times][:, nodes])
    if links is None:
        assert part.strain is None and part.stress is None
    else:
        np.testing.assert_array_equal(part.strain, full.strain[times][:, links])
        np.testing.assert_array_equal(part.stress, full.stress[times][:, links])


@pytest.fixture(scope="module", params=["force", "displacement"])
def control(request):
    return request.param


@pytest.fixture(scope="module")
def fulls(control):
    scene = _scene(control)
    return scene, {name: _solve(scene, name) for name in RUNS}


@pytest.mark.parametrize("name", list(RUNS))
def test_response_only_equals_the_full_response_and_holds_no_field(fulls, name):
    scene, full = fulls
    part = _solve(scene, name, "response")
    assert part.stats.method == full[name].stats.method
    _assert_kept_equal(full[name], part, None, None, None)
    assert part.kept.times.size == 0 and "response only" in part.kept.describe()
    assert np.max(np.abs(part.response)) > 0


@pytest.mark.parametrize("name", list(RUNS))
def test_selected_times_nodes_and_links_equal_the_full_fields(fulls, name):
    scene, full = fulls
    idx = np.searchsorted(T, TIMES)
    part = _solve(scene, name, kn.Keep(times=TIMES, nodes=NODES, links=LINKS))
    _assert_kept_equal(full[name], part, idx, NODES, LINKS)
    np.testing.assert_array_equal(part.kept.times, idx)


@pytest.mark.parametrize("name", list(RUNS))
def test_nodes_alone_or_links_alone(fulls, name):
    scene, full = fulls
    every = np.arange(T.size)
    nodes = _solve(scene, name, kn.Keep(nodes=NODES))
    _assert_kept_equal(full[name], nodes, every, NODES, None)
    links = _solve(scene, name, kn.Keep(links=LINKS, times=TIMES[2:]))
    _assert_kept_equal(full[name], links, np.searchsorted(T, TIMES[2:]), None, LINKS)


@pytest.mark.parametrize("name", ["embedded", "schur", "volterra", "reduced"])
def test_streamed_fields_equal_the_full_ones_and_map_their_files(fulls, name, tmp_path):
    scene, full = fulls
    out = tmp_path / "fields"
    part = _solve(scene, name, kn.Keep(path=out))
    _assert_kept_equal(full[name], part, np.arange(T.size), np.arange(scene.net.n_nodes),
                       np.arange(scene.net.n_links))
    assert sorted(p.name for p in out.iterdir()) == ["displacement.npy", "strain.npy",
                                                     "stress.npy"]
    assert isinstance(part.strain, np.memmap) and not part.strain.flags.writeable
    np.testing.assert_array_equal(np.load(out / "stress.npy"), full[name].stress)


def test_embedded_streamed_subset_on_every_node_goes_through_the_selecting_loop(tmp_path):
    """A subset of links with every node: the compiled loop's gathering branch (not
    the full copy) must give the full loop's numbers."""
    scene = _scene()
    full = _solve(scene, "embedded")
    links = np.arange(1, scene.net.n_links)
    part = _solve(scene, "embedded", kn.Keep(nodes="all", links=links, path=tmp_path / "o"))
    _assert_kept_equal(full, part, np.arange(T.size), np.arange(scene.net.n_nodes), links)


def test_green_strain_and_a_static_scene(tmp_path):
    green = _scene(strain="green")
    full = _solve(green, "embedded")
    part = _solve(green, "embedded", kn.Keep(times=TIMES, links=LINKS))
    _assert_kept_equal(full, part, np.searchsorted(T, TIMES), None, LINKS)
    static = _scene(spec=kn.Prony([], gamma0=1.0))
    full = kn.solve(static, t_eval=T)
    assert full.stats.method == "ida/static"
    part = kn.solve(static, t_eval=T, keep=kn.Keep(nodes=NODES, times=TIMES))
    _assert_kept_equal(full, part, np.searchsorted(T, TIMES), NODES, None)
    assert kn.solve(static, t_eval=T, keep="response").displacement is None


def test_all_is_the_default_and_keeps_everything():
    scene = _scene()
    sol = kn.solve(scene, t_eval=T)
    assert sol.kept.full and sol.displacement.shape == (T.size, scene.net.n_nodes, 2)
    again = kn.solve(scene, t_eval=T, keep="all")
    np.testing.assert_array_equal(again.strain, sol.strain)


# -- exports ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def partial():
    scene = _scene()
    return (kn.solve(scene, t_eval=T), kn.solve(scene, t_eval=T, keep=kn.Keep(
        times=TIMES, nodes=NODES, links=LINKS)), kn.solve(scene, t_eval=T, keep="response"))


def test_npz_of_a_partial_solution_says_what_it_holds(partial, tmp_path):
    full, part, resp = partial
    npz, _ = part.save(tmp_path / "part")
    data = kn.Solution.load_npz(npz)
    np.testing.assert_array_equal(data["strain"], part.strain)
    np.testing.assert_array_equal(data["kept_nodes"], NODES)
    np.testing.assert_array_equal(data["kept_links"], LINKS)
    np.testing.assert_array_equal(data["t"][data["kept_times"]], TIMES)
    npz, _ = resp.save(tmp_path / "resp")
    data = kn.Solution.load_npz(npz)
    assert "displacement" not in data and "strain" not in data
    assert "response only" in str(data["kept"])
    np.testing.assert_array_equal(data["response"], full.response)


def test_field_csv_of_a_partial_solution_writes_the_kept_rows(partial, tmp_path):
    pd = pytest.importorskip("pandas")
    full, part, resp = partial
    part.save(tmp_path / "part", fields=True)
    nodes = pd.read_csv(tmp_path / "part.nodes.csv")
    assert len(nodes) == TIMES.size * len(NODES)
    row = nodes[(nodes.node == 7) & (nodes.t == TIMES[2])].iloc[0]
    k = int(np.searchsorted(T, TIMES[2]))
    assert row.u_y == full.displacement[k, 7, 1] and row.u_x == full.displacement[k, 7, 0]
    links = pd.read_csv(tmp_path / "part.links.csv")
    row = links[(links.link == 40) & (links.t == TIMES[3])].iloc[0]
    k = int(np.searchsorted(T, TIMES[3]))
    assert row.strain == full.strain[k, 40] and row.a == full.network.links[40, 0]
    with pytest.warns(UserWarning, match="nodes.csv, .*links.csv not written.*response only"):
        resp.save(tmp_path / "resp", fields=True)
    assert not (tmp_path / "resp.nodes.csv").exists()
    assert (tmp_path / "resp.csv").exists()


def test_paraview_series_of_a_partial_solution(partial, tmp_path):
    full, part, resp = partial
    pvd = part.save_vtk(tmp_path / "vtk")
    files = [d.get("file") for d in ET.parse(pvd).getroot().iter("DataSet")]
    times = [float(d.get("timestep")) for d in ET.parse(pvd).getroot().iter("DataSet")]
    assert len(files) == TIMES.size and times == TIMES.tolist()
    meshio = pytest.importorskip("meshio")
    m = meshio.read(tmp_path / "vtk" / files[2])
    k = int(np.searchsorted(T, TIMES[2]))
    u = m.point_data["displacement"]
    np.testing.assert_array_equal(u[NODES, :2], full.displacement[k, NODES])
    others = np.setdiff1d(np.arange(full.network.n_nodes), NODES)
    assert np.all(np.isnan(u[others, :2]))  # absent, never zeros that look like data
    strain = m.cell_data["strain"][0]
    np.testing.assert_array_equal(strain[LINKS], full.strain[k, LINKS])
    assert np.all(np.isnan(np.delete(strain, LINKS)))
    with pytest.raises(ValueError, match="save_vtk.*response only"):
        resp.save_vtk(tmp_path / "none")


def test_xarray_of_a_partial_solution_names_what_it_holds(partial):
    pytest.importorskip("xarray")
    full, part, resp = partial
    ds = part.to_xarray()
    assert ds["strain"].dims == ("field_time", "kept_link")
    np.testing.assert_array_equal(ds["kept_link"], LINKS)
    np.testing.assert_array_equal(ds["field_time"], TIMES)
    assert "displacement" not in resp.to_xarray() and resp.to_xarray().attrs["kept"]


# -- bad values, memory ------------------------------------------------------------------
BAD = [("everything", "keep must be one of"), (kn.Keep(times=[1.234]), "keep: times"),
       (kn.Keep(nodes=[9999]), "keep: nodes"), (kn.Keep(links=[0.5]), "keep: links"),
       (kn.Keep(links=np.ones(3, dtype=bool)), "keep: links"), (3, "keep must be"),
       (kn.Keep(times="late"), "keep: times")]


@pytest.mark.parametrize("name", ["embedded", "volterra", "recursion", "reduced"])
@pytest.mark.parametrize("keep, message", BAD)
def test_a_bad_keep_is_a_value_error_naming_it_before_any_work(keep, message, name,
                                                               monkeypatch):
    method, options = RUNS[name]

    def never(*args, **kwargs):
        raise AssertionError("the method ran")

    monkeypatch.setitem(METHODS, method, never)
    with pytest.raises(ValueError, match=message):
        kn.solve(_scene(), method, t_eval=T, keep=keep, **options)


def test_a_path_that_is_a_file_is_refused(tmp_path):
    f = tmp_path / "f"
    f.write_text("")
    with pytest.raises(ValueError, match="keep: path"):
        kn.solve(_scene(), t_eval=T, keep=kn.Keep(path=f))


def test_the_memory_estimate_counts_only_what_is_kept(monkeypatch):
    """lattice(500, 500) keeping the response only must not be refused for outputs it
    will not store; keeping every field it is (at an available memory in between)."""
    scene = kn.Scene(kn.lattice(500, 500), SPEC, kn.OnOff(1e-3, 0.0, 40.0), t_end=80.0)
    t = np.linspace(0.0, 80.0, 401)
    kept = {k: kn.model.keep.resolve_keep(k, scene.net, t, 80.0) for k in ("all", "response")}
    full = estimate.estimate_solve(scene, t.size, "ida", kept=kept["all"])
    resp = estimate.estimate_solve(scene, t.size, "ida", kept=kept["response"])
    assert full.total == estimate.estimate_solve(scene, t.size, "ida").total
    assert resp.parts["outputs"] < 1e7 < 1e9 < full.parts["outputs"]
    limit = (resp.total + full.total) // 2
    monkeypatch.setattr(estimate, "available_memory", lambda: limit)
    estimate.check_memory(scene, t.size, "ida", kept=kept["response"])
    with pytest.raises(kn.InsufficientMemory, match="keep fewer fields"):
        estimate.check_memory(scene, t.size, "ida", kept=kept["all"])
    streamed = kn.model.keep.resolve_keep(kn.Keep(path="unused"), scene.net, t, 80.0)
    assert estimate.estimate_solve(scene, t.size, "ida", kept=streamed).total < limit


# -- scenes with load groups, mass or damping ------------------------------------------
# Every group's response and the reactions are kept at every output whatever keep=
# says (from the response part of the plan, not from kept fields), and the velocities
# like the displacements: each is compared with the full solve's for exact equality.
G_T = np.linspace(0.0, 6.0, 31)
G_TIMES, G_NODES, G_LINKS = [0, 5, 12, 20, 30], [3, 10, 13, 24], [0, 7, 33]


def _grouped():
    """Force groups along two directions and displacement groups along +y and -x."""
    net = kn.lattice(5, 5)
    return kn.Scene(net, kn.Prony([0.5, 3.0], gamma0=0.3, gammas=[0.4, 0.3]), [
        kn.LoadGroup([20, 21, 22], kn.OnOff(0.08, 0.0, 4.0), direction=(0.0, 1.0)),
        kn.LoadGroup([9, 14, 19], kn.Table([0.5, 2.0, 3.5], [0.02, 0.05, -0.01]),
                     direction=(1.0, -0.5)),
        kn.LoadGroup([24], kn.Table([0.0, 1.0, 5.0], [0.0, 0.02, 0.01]), direction=(0, 1),
                     control="displacement"),
        kn.LoadGroup([10], kn.Step(0.005, t_on=2.5), vectors=[[-2.0, 0.0]],
                     control="displacement")], t_end=6.0)


def _massed(control="force"):
    mass = np.linspace(0.2, 0.6, 25)
    mass[5] = 0.0  # a massless node: NaN velocity, no unknown
    amp = 1e-2 if control == "force" else 1e-3
    return kn.Scene(kn.lattice(5, 5), SPEC, kn.OnOff(amp, 0.0, 3.0), t_end=6.0, mass=mass,
                    damping=0.1, control=control)


G_RUNS = {"grouped/sparse": (_grouped, "ida", dict(linsolver="sparse")),
          "grouped/schur": (_grouped, "ida", dict(linsolver="schur")),
          "grouped/volterra": (_grouped, "volterra", dict(dt=0.05)),
          "grouped/recursion": (_grouped, "recursion", dict(dt=0.05)),
          "massed/force": (_massed, "ida", {}),
          "massed/displacement": (lambda: _massed("displacement"), "ida",
                                  dict(linsolver="schur"))}


@pytest.fixture(scope="module", params=list(G_RUNS))
def general(request):
    make, method, options = G_RUNS[request.param]
    scene = make()

    def run(keep="all"):
        return kn.solve(scene, method, rtol=1e-8, t_eval=G_T, keep=keep, **options)
    return scene, run, run()


def _assert_reported_equal(full, part):
    for name in ("response", "responses", "reactions", "reaction_dofs", "load", "t"):
        np.testing.assert_array_equal(getattr(part, name), getattr(full, name), err_msg=name)
    assert np.max(np.abs(part.reactions)) > 0 and part.responses.shape == full.responses.shape


@pytest.mark.parametrize("keep", ["response", kn.Keep(times=G_T[G_TIMES], nodes=G_NODES,
                                                       links=G_LINKS),
                                  kn.Keep(links=G_LINKS), kn.Keep(nodes=G_NODES)],
                         ids=["response", "times-nodes-links", "links", "nodes"])
def test_groups_and_mass_keep_responses_reactions_and_the_kept_fields(general, keep):
    scene, run, full = general
    part = run(keep)
    assert part.stats.method == full.stats.method
    _assert_reported_equal(full, part)
    times = np.arange(G_T.size) if keep == "response" or keep.times is None else G_TIMES
    nodes = None if keep == "response" or keep.nodes is None else G_NODES
    links = None if keep == "response" or keep.links is None else G_LINKS
    _assert_kept_equal(full, part, times, nodes, links)
    if full.velocity is None:
        assert part.velocity is None
    elif nodes is None:
        assert part.velocity is None
    else:
        np.testing.assert_array_equal(part.velocity, full.velocity[times][:, nodes])


def test_the_velocity_of_a_massless_node_stays_nan_and_a_massed_one_moves():
    scene = _massed()
    full = kn.solve(scene, rtol=1e-8, t_eval=G_T)
    part = kn.solve(scene, rtol=1e-8, t_eval=G_T, keep=kn.Keep(nodes=[1, 5, 17],
                                                                 times=G_T[3:9]))
    np.testing.assert_array_equal(part.velocity, full.velocity[3:9][:, [1, 5, 17]])
    assert np.all(part.velocity[:, 0] == 0.0)  # node 1: clamped
    assert np.all(np.isnan(part.velocity[:, 1]))  # node 5: massless
    assert np.max(np.abs(part.velocity[:, 2])) > 0


def test_streamed_velocity_of_a_massed_scene_maps_its_file(tmp_path):
    scene = _massed()
    full = kn.solve(scene, rtol=1e-8, t_eval=G_T)
    part = kn.solve(scene, rtol=1e-8, t_eval=G_T, keep=kn.Keep(nodes=G_NODES,
                                                               path=tmp_path / "o"))
    assert isinstance(part.velocity, np.memmap)
    np.testing.assert_array_equal(np.load(tmp_path / "o" / "velocity.npy"),
                                  full.velocity[:, G_NODES])
    _assert_reported_equal(full, part)


@pytest.mark.parametrize("make", [_grouped, _massed], ids=["grouped", "massed"])
def test_what_the_plan_stores_is_what_it_says_and_the_estimate_bounds_it(make):
    """The plan's buffers hold exactly the columns it names, the response part a small
    fraction of the whole state; the memory estimate counts at least that."""
    from kelvinnet.assembly import Assembly
    from kelvinnet.assembly.outputs import OutputPlan
    from kelvinnet.model.keep import resolve_keep
    scene = make()
    asm = Assembly(scene)
    for keep in ("all", "response", kn.Keep(times=G_T[G_TIMES], nodes=G_NODES),
                 kn.Keep(links=G_LINKS)):
        kept = resolve_keep(keep, scene.net, G_T, scene.t_end)
        plan = OutputPlan(asm, kept, G_T.size)
        Y = np.random.default_rng(0).normal(size=(G_T.size, asm.n_y))
        plan.keep_state(np.arange(G_T.size), Y)
        held = [*plan.buffers] + ([plan.V] if plan.V is not None else [])
        assert sum(a.nbytes for a in held) == plan.nbytes()
        if not kept.full:
            assert plan.Xr.shape == (G_T.size, plan.rcols.size)
            assert plan.Xf.shape == (kept.times.size, plan.fcols.size)
            assert plan.rcols.size < asm.n_free and plan.rlinks.size < asm.n_links
        part = estimate._kept_sizes(scene, G_T.size, kept)
        assert 8 * (part[0] + part[1]) >= plan.nbytes()
    every = resolve_keep("all", scene.net, G_T, scene.t_end)
    resp = resolve_keep("response", scene.net, G_T, scene.t_end)
    assert (OutputPlan(asm, resp, G_T.size).nbytes()
            < 0.6 * OutputPlan(asm, every, G_T.size).nbytes())


def test_exports_of_a_partial_grouped_or_massed_solution(tmp_path):
    pd = pytest.importorskip("pandas")
    scene = _massed()
    full = kn.solve(scene, rtol=1e-8, t_eval=G_T)
    part = kn.solve(scene, rtol=1e-8, t_eval=G_T,
                    keep=kn.Keep(times=G_T[G_TIMES], nodes=G_NODES))
    with pytest.warns(UserWarning, match="links.csv not written.*displacements of 4"):
        part.save(tmp_path / "p", fields=True)
    nodes = pd.read_csv(tmp_path / "p.nodes.csv")
    row = nodes[(nodes.node == 13) & (nodes.t == G_T[12])].iloc[0]
    assert row.v_y == full.velocity[12, 13, 1] and row.u_x == full.displacement[12, 13, 0]
    react = pd.read_csv(tmp_path / "p.reactions.csv")
    assert len(react) == G_T.size * full.reaction_dofs.shape[0]
    np.testing.assert_array_equal(react.reaction.to_numpy().reshape(G_T.size, -1),
                                  full.reactions)
    data = kn.Solution.load_npz(tmp_path / "p.npz")
    np.testing.assert_array_equal(data["velocity"], part.velocity)
    np.testing.assert_array_equal(data["reactions"], full.reactions)
    meshio = pytest.importorskip("meshio")
    with pytest.warns(UserWarning, match="save_vtk: strain and stress not written"):
        pvd = part.save_vtk(tmp_path / "vtk")
    files = [d.get("file") for d in ET.parse(pvd).getroot().iter("DataSet")]
    m = meshio.read(tmp_path / "vtk" / files[2])
    np.testing.assert_array_equal(m.point_data["velocity"][G_NODES, :2],
                                  full.velocity[12, G_NODES])
    assert np.all(np.isnan(m.point_data["velocity"][[0, 7], :2]))
    held = full.reaction_dofs
    np.testing.assert_array_equal(m.point_data["reaction"][held[:, 0], held[:, 1]],
                                  full.reactions[12])
    grouped = kn.solve(_grouped(), rtol=1e-8, t_eval=G_T, keep="response")
    with pytest.warns(UserWarning, match="nodes.csv, .*links.csv not written"):
        grouped.save(tmp_path / "g", fields=True)
    groups = pd.read_csv(tmp_path / "g.groups.csv")
    assert len(groups) == G_T.size * 4 and (tmp_path / "g.reactions.csv").exists()
