"""Results out: .npz with geometry, CSV that pandas reads as it is, ParaView series,
xarray, and all-or-nothing writes."""

import dataclasses
import subprocess
import sys
import textwrap
import xml.etree.ElementTree as ET

import numpy as np
import pytest

import kelvinnet as kn
from kelvinnet.export import COLUMNS


@pytest.fixture(scope="module")
def sol():
    scene = kn.Scene(kn.lattice(3, 3), kn.Prony.paper(), kn.OnOff(0.1, 0.0, 40.0), t_end=80.0)
    return kn.solve(scene, t_eval=np.linspace(0.0, 80.0, 6))


def test_npz_carries_the_geometry_so_fields_can_be_redrawn(sol, tmp_path):
    npz, _ = sol.save(tmp_path / "run")
    data = kn.Solution.load_npz(npz)
    net = sol.network
    for key in ("positions", "links", "fixed", "loaded", "direction"):
        np.testing.assert_array_equal(data[key], getattr(net, key))
    assert int(data["dim"]) == 2 and str(data["control"]) == "force"
    # redraw the link strain from the saved geometry and displacements alone
    X, L = data["positions"], data["links"]
    D = X[L[:, 1]] - X[L[:, 0]]
    d = data["displacement"][:, L[:, 1]] - data["displacement"][:, L[:, 0]]
    strain = np.einsum("lc,tlc->tl", D, d) / np.einsum("lc,lc->l", D, D)
    np.testing.assert_allclose(strain, data["strain"], rtol=0, atol=1e-14)
    assert np.max(np.abs(data["strain"])) > 1e-3


def test_every_csv_reads_with_pandas_as_it_is(sol, tmp_path):
    pd = pytest.importorskip("pandas")
    sol.save(tmp_path / "run", fields=True, units={"time": "s", "length": "mm"})
    kn.Prony.paper().to_csv(tmp_path / "prony.csv")
    written = sorted(p.name for p in tmp_path.glob("*.csv"))
    assert written == ["prony.csv", "run.columns.csv", "run.csv", "run.links.csv",
                       "run.nodes.csv", "run.reactions.csv"]
    frames = {name: pd.read_csv(tmp_path / name) for name in written}
    series = frames["run.csv"]
    assert list(series.columns) == ["t", "load", "response"]
    assert all(series.dtypes == np.float64)
    np.testing.assert_array_equal(series.t, sol.t)
    np.testing.assert_array_equal(series.response, sol.response)
    nodes, links = frames["run.nodes.csv"], frames["run.links.csv"]
    assert list(nodes.columns) == ["t", "node", "x", "y", "u_x", "u_y"]
    assert list(links.columns) == ["t", "link", "a", "b", "strain", "stress"]
    k = 3  # one output time, read back as the solver wrote it
    at = nodes[nodes.t == sol.t[k]]
    np.testing.assert_array_equal(at[["u_x", "u_y"]].to_numpy(), sol.displacement[k])
    np.testing.assert_array_equal(links[links.t == sol.t[k]].stress, sol.stress[k])
    # the column table names every column of every file written with it
    table = frames["run.columns.csv"]
    assert list(table.columns) == ["file", "column", "meaning", "unit"]
    for name in ("run.csv", "run.nodes.csv", "run.links.csv", "run.reactions.csv"):
        listed = table[table.file == name].column.tolist()
        assert listed == list(frames[name].columns)
    assert table.meaning.str.len().min() > 5 and table.unit.notna().all()
    units = dict(zip(table.column, table.unit))
    assert units["t"] == "s" and units["u_x"] == "mm" and units["stress"] == "[modulus]"
    assert units["load"] == "[modulus]/mm"  # a force under force control
    assert set(table.column) <= set(COLUMNS)


@pytest.mark.parametrize("net", [kn.chain(3), kn.lattice(3, 3)], ids=["1d", "2d"])
def test_paraview_series_round_trips_through_meshio(net, tmp_path):
    meshio = pytest.importorskip("meshio")
    scene = kn.Scene(net, kn.Prony.paper(), kn.OnOff(0.1, 0.0, 40.0), t_end=80.0)
    sol = kn.solve(scene, t_eval=np.linspace(0.0, 80.0, 5))
    pvd = sol.save_vtk(tmp_path / "vtk", name="creep")
    entries = ET.parse(pvd).getroot().find("Collection").findall("DataSet")
    times = np.array([float(e.get("timestep")) for e in entries])
    np.testing.assert_array_equal(times, sol.t)
    dim = net.dim
    for k, entry in enumerate(entries):
        mesh = meshio.read(pvd.parent / entry.get("file"))
        np.testing.assert_array_equal(mesh.points[:, :dim], net.positions)
        assert not mesh.points[:, dim:].any()
        (block,) = mesh.cells
        assert block.type == "line"
        np.testing.assert_array_equal(block.data, net.links)
        u = mesh.point_data["displacement"]
        np.testing.assert_array_equal(u[:, :dim], sol.displacement[k])
        assert u.shape[1] == 3 and not u[:, dim:].any()
        np.testing.assert_array_equal(mesh.cell_data["strain"][0], sol.strain[k])
        np.testing.assert_array_equal(mesh.cell_data["stress"][0], sol.stress[k])
        np.testing.assert_array_equal(mesh.point_data["loaded"] == 1,
                                      np.isin(np.arange(net.n_nodes), net.loaded))
        np.testing.assert_array_equal(mesh.point_data["fixed"], net.fixed.sum(axis=1))


def test_to_xarray_has_named_dimensions_and_units(sol):
    pytest.importorskip("xarray")
    ds = sol.to_xarray(units={"time": "s"})
    assert ds.displacement.dims == ("time", "node", "axis")
    assert ds.strain.dims == ("time", "link") and ds.response.dims == ("time",)
    assert list(ds.axis.values) == ["x", "y"]
    np.testing.assert_array_equal(ds.time.values, sol.t)
    np.testing.assert_array_equal(ds.displacement.sel(axis="y").values, sol.displacement[..., 1])
    for name in list(ds.data_vars) + ["time", "node", "link"]:
        assert ds[name].attrs.get("units"), name
        assert ds[name].attrs.get("long_name"), name
    assert ds.time.attrs["units"] == "s" and ds.strain.attrs["units"] == "1"
    np.testing.assert_array_equal(ds.position.values, sol.network.positions)


def test_outputs_that_need_the_network_say_so(sol, tmp_path):
    bare = dataclasses.replace(sol, network=None)
    with pytest.raises(ValueError, match="save_vtk needs the network"):
        bare.save_vtk(tmp_path)
    with pytest.raises(ValueError, match="needs the network"):
        bare.save(tmp_path / "run", fields=True)
    assert not list(tmp_path.iterdir())
    npz, _ = bare.save(tmp_path / "run")  # the fields alone still save
    assert "positions" not in kn.Solution.load_npz(npz)


def test_a_write_error_leaves_nothing_behind_and_names_the_file(tmp_path):
    """A real write error, not a mock: the process may write no file above 64 kB
    (RLIMIT_FSIZE, SIGXFSZ ignored, so write() fails with EFBIG as on a full disk); the
    ParaView series at 4 kB, so its index fails after some .vtu files are complete."""
    script = textwrap.dedent(f"""
        import resource, signal, sys
        import numpy as np
        import kelvinnet as kn
        sol = kn.solve(kn.Scene(kn.lattice(6, 6), kn.Prony.paper(), kn.Step(0.1),
                                t_end=10.0), t_eval=np.linspace(0, 10, 200))
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        for limit, call in ((65536, lambda: sol.save({str(tmp_path / 'run')!r}, fields=True)),
                            (4096, lambda: sol.save_vtk({str(tmp_path / 'vtk')!r}))):
            resource.setrlimit(resource.RLIMIT_FSIZE, (limit, 65536))
            try:
                call()
            except OSError as exc:
                print("OSError:", exc)
            else:
                sys.exit("no error")
    """)
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stderr + out.stdout
    lines = [ln for ln in out.stdout.splitlines() if ln.startswith("OSError")]
    assert len(lines) == 2
    assert "run." in lines[0] and str(tmp_path) in lines[0]
    assert "vtk" in lines[1] and (".vtu" in lines[1] or ".pvd" in lines[1])
    left = [p.name for p in tmp_path.rglob("*") if p.is_file()]
    assert left == [], left


def test_to_xarray_without_xarray_names_the_extra(sol, monkeypatch):
    monkeypatch.setitem(sys.modules, "xarray", None)
    with pytest.raises(ImportError, match=r"kelvinnet\[xarray\]"):
        sol.to_xarray()


def test_a_dotted_base_name_keeps_its_dots(sol, tmp_path):
    npz, csv = sol.save(tmp_path / "run.v2")
    assert (npz.name, csv.name) == ("run.v2.npz", "run.v2.csv")
    assert (tmp_path / "run.v2.columns.csv").is_file()


def test_every_csv_the_command_line_writes_reads_with_pandas_and_is_documented(tmp_path):
    """kelvinnet paper and run write tables that pandas reads with no options, under the
    same column names as Solution.save, each beside a .columns.csv giving every column's
    meaning and unit."""
    import subprocess
    import sys
    from pathlib import Path

    pd = pytest.importorskip("pandas")
    cli = Path(sys.executable).with_name("kelvinnet")
    out = tmp_path / "paper"
    r = subprocess.run([str(cli), "paper", "--size", "4", "--quick", "--out", str(out)],
                       capture_output=True, text=True, cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stderr
    tables = [p for p in out.rglob("*.csv") if not p.name.endswith(".columns.csv")]
    assert {p.stem for p in tables} >= {"creep", "moduli_device", "hysteresis", "strainmap"}
    for p in tables:
        frame = pd.read_csv(p)
        assert len(frame) > 0 and all(frame[c].dtype.kind in "fi" for c in frame.columns), p
        doc = pd.read_csv(p.with_name(p.stem + ".columns.csv"))
        assert list(doc["column"]) == list(frame.columns), p
        assert set(doc["file"]) == {p.name}
        assert doc["meaning"].str.len().min() > 0 and doc["unit"].str.len().min() > 0
    creep = pd.read_csv(out / "creep.csv")
    assert list(creep.columns[:3]) == ["t", "load", "response"]  # as Solution.save names them
