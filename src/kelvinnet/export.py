"""Results out: ``.npz`` and CSV with the geometry, ParaView time series, xarray.

A plain-record layer like :mod:`kelvinnet.solution` (numpy only, imports no other layer):
it reads a :class:`~kelvinnet.solution.Solution` and its network by their attributes.

Every file is written under a temporary name in the target directory and moved into
place only when all files of the call are complete; on any write error (a full disk, a
file size limit, permissions) the temporaries are removed and an ``OSError`` names the
file that failed.  Column names follow one scheme everywhere (``COLUMNS``); units are
the model's own (kelvinnet is unit-agnostic): ``[time]`` is the unit of the relaxation
times, ``[length]`` that of the positions, ``[modulus]`` that of ``K~ = W''(0)`` (the
link energy per unit strain squared), ``[force] = [modulus]/[length]``.  Pass
``units={"time": "s", "length": "mm", "modulus": "N mm"}`` to have them spelled out.
"""

from __future__ import annotations

import base64
import csv
import json
import os
import tempfile
import warnings
from pathlib import Path
from typing import Callable
from xml.sax.saxutils import quoteattr

import numpy as np

__all__ = ["COLUMNS", "atomic_write", "save", "save_vtk", "to_xarray", "unit"]

AXES = ("x", "y", "z")

#: name -> (meaning, unit) of every column and field kelvinnet writes.  ``{ctrl}``
#: entries depend on the control (force or displacement) and are resolved by unit().
COLUMNS: dict[str, tuple[str, str]] = {
    "t": ("output time", "[time]"),
    "load": ("load value at t: force per loaded node along the load direction (force "
             "control) or prescribed displacement of the loaded nodes along it "
             "(displacement control); the right limit at a breakpoint", "{load}"),
    "response": ("mean displacement of the loaded nodes along the load direction (force "
                 "control) or total reaction force on them along it (displacement control)",
                 "{response}"),
    "node": ("node index (0-based)", "1"),
    "group": ("load group index (0-based, the order of the Scene's list of LoadGroup); "
              "load and response are that group's, by its own control", "1"),
    "axis": ("coordinate axis of the degree of freedom (0: x, 1: y, 2: z)", "1"),
    "reaction": ("internal force at a clamped or prescribed degree of freedom (sum of the "
                 "link forces there): the force its support or prescribed motion applies",
                 "[force]"),
    "link": ("link index (0-based)", "1"),
    "a": ("first node of the link", "1"),
    "b": ("second node of the link", "1"),
    **{c: (f"reference position, {c} component", "[length]") for c in AXES},
    **{f"u_{c}": (f"nodal displacement, {c} component", "[length]") for c in AXES},
    **{f"v_{c}": (f"nodal velocity, {c} component", "[length]/[time]") for c in AXES},
    "strain": ("link strain e (the scene's strain measure)", "1"),
    "stress": ("link stress s = sigma_e(e) - sum_n Q_n", "[modulus]"),
    "fixed": ("number of clamped axes of the node", "1"),
    "loaded": ("1 if the node is loaded, else 0", "1"),
    # the command line's tables (kelvinnet run / paper)
    "exact": ("exact response at t (same meaning as response)", "{response}"),
    "omega": ("angular frequency of the cosine load", "1/[time]"),
    "f": ("frequency of the cosine load, omega / (2 pi)", "1/[time]"),
    "E_storage_exact": ("storage modulus E'(omega) of one device, exact", "[modulus]"),
    "E_loss_exact": ("loss modulus E''(omega) of one device, exact", "[modulus]"),
    "E_storage_run": ("storage part of load amplitude / response amplitude, from the "
                      "time-domain run (device: E'; lattice: E' / (K~ c))", "{ratio}"),
    "E_loss_run": ("loss part of load amplitude / response amplitude, from the "
                   "time-domain run (device: E''; lattice: E'' / (K~ c))", "{ratio}"),
    "E_storage_scaled": ("lattice storage ratio times K~ c (c the static compliance): "
                         "the device's E'", "[modulus]"),
    "E_loss_scaled": ("lattice loss ratio times K~ c: the device's E''", "[modulus]"),
    "rel_err_storage": ("relative error of E_storage_run against E_storage_exact", "1"),
    "rel_err_loss": ("relative error of E_loss_run against E_loss_exact", "1"),
    "tan_delta_run": ("loss tangent E_loss_run / E_storage_run", "1"),
    "tan_delta_device": ("loss tangent E'' / E' of one device, exact", "1"),
    "rel_err_tan_delta": ("relative error of tan_delta_run against tan_delta_device", "1"),
    "fit_residual": ("relative residual of the harmonic (plus transient) fit", "1"),
    "steps": ("IDA steps of the run", "1"),
    "cycle": ("load cycle (1-based)", "1"),
    "work_per_cycle": ("work of the loaded nodes' forces over the cycle", "[modulus]"),
    "loop_area": ("area of the (response, load) loop times the number of loaded nodes",
                  "[modulus]"),
    "rel_diff": ("|loop_area / work_per_cycle - 1|", "1"),
    "drift": ("change of the response over the cycle", "[length]"),
    **{f"{c}{end}": (f"deformed position of the link's node {end}, {c} component",
                     "[length]") for c in AXES for end in "ab"},
}
_BY_CONTROL = {"force": {"load": "[force]", "response": "[length]",
                         "ratio": "[force]/[length]"},
               "displacement": {"load": "[length]", "response": "[force]",
                                "ratio": "[force]/[length]"}}


def unit(name: str, control: str = "", units: dict[str, str] | None = None) -> str:
    """The unit of column ``name``: ``[time]``-style, or spelled out by ``units``."""
    u = COLUMNS[name][1]
    if u.startswith("{"):
        u = _BY_CONTROL.get(control, {}).get(u[1:-1], "[force] or [length] (by control)")
    u = u.replace("[force]", "[modulus]/[length]")
    for base, text in (units or {}).items():
        if base not in ("time", "length", "modulus"):
            raise ValueError(f"units keys must be 'time', 'length', 'modulus', got {base!r}")
        u = u.replace(f"[{base}]", str(text))
    return u


def column_rows(file: str, columns: list[str], control: str = "",
                units: dict[str, str] | None = None) -> list[tuple[str, str, str, str]]:
    """``(file, column, meaning, unit)`` for every column of a table the package writes:
    the rows of its ``.columns.csv``."""
    return [(file, c, COLUMNS[c][0], unit(c, control, units)) for c in columns]


def write_column_table(path: Path, rows: list[tuple[str, str, str, str]]) -> None:
    """Write a ``.columns.csv`` (``file, column, meaning, unit``) at ``path``."""
    _write_column_table(rows)(Path(path))


# -- all-or-nothing writes -----------------------------------------------------------
def atomic_write(items: list[tuple[Path, Callable[[Path], None]]]) -> list[Path]:
    """Run ``writer(tmp)`` for each ``(path, writer)``, then move every ``tmp`` to its
    ``path``.  Any failure removes every temporary and raises ``OSError`` naming the file."""
    done: list[tuple[Path, Path]] = []
    try:
        for path, writer in items:
            path = Path(path)
            try:
                path.parent.mkdir(parents=True, exist_ok=True)
                fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp",
                                           dir=path.parent)
                os.close(fd)
                done.append((Path(tmp), path))
                writer(Path(tmp))
            except OSError as exc:
                raise OSError(exc.errno, f"cannot write {str(path)!r}: "
                              f"{exc.strerror or exc}") from None
        for tmp, path in done:
            try:
                os.replace(tmp, path)
            except OSError as exc:
                raise OSError(exc.errno, f"cannot write {str(path)!r}: "
                              f"{exc.strerror or exc}") from None
    except BaseException:
        for tmp, _ in done:
            tmp.unlink(missing_ok=True)
        raise
    return [path for _, path in done]


def _write_csv(header: list[str], columns: list[np.ndarray]) -> Callable[[Path], None]:
    """One header row, then the columns; floats as Python's shortest round-trip repr
    (always with a '.' or an exponent, so a float column never reads back as int)."""
    def write(tmp: Path) -> None:
        texts = [list(map(repr, np.asarray(c).tolist())) for c in columns]
        with open(tmp, "w", newline="") as fh:
            fh.write(",".join(header) + "\n")
            for row in zip(*texts):
                fh.write(",".join(row) + "\n")
    return write


def _write_column_table(rows: list[tuple[str, str, str, str]]) -> Callable[[Path], None]:
    def write(tmp: Path) -> None:
        with open(tmp, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["file", "column", "meaning", "unit"])
            w.writerows(rows)
    return write


# -- geometry --------------------------------------------------------------------------
def _geometry(sol) -> dict[str, np.ndarray] | None:
    net = getattr(sol, "network", None)
    if net is None:
        return None
    return {"positions": np.asarray(net.positions), "links": np.asarray(net.links),
            "fixed": np.asarray(net.fixed), "loaded": np.asarray(net.loaded),
            "direction": np.asarray(net.direction), "dim": np.int64(net.dim)}


def _require_geometry(sol, what: str) -> dict[str, np.ndarray]:
    geo = _geometry(sol)
    if geo is None:
        raise ValueError(f"{what} needs the network: this Solution carries none (solutions "
                         "from kelvinnet.solve do)")
    return geo


# -- partial solutions (keep=) -----------------------------------------------------------
def _kept(sol):
    """``(times, nodes, links, full)`` of what ``sol`` holds: index arrays into
    ``sol.t``, the network's nodes and links (``Solution.kept``; every one when the
    Solution has no record of it)."""
    kept = getattr(sol, "kept", None)
    if kept is not None and not kept.full:
        return kept.times, kept.nodes, kept.links, False
    n_t = sol.t.size
    n_nodes = sol.displacement.shape[1] if sol.displacement is not None else 0
    n_links = sol.strain.shape[1] if sol.strain is not None else 0
    return np.arange(n_t), np.arange(n_nodes), np.arange(n_links), True


def _say_not_kept(sol, what: str, missing: list[str]) -> None:
    if missing:
        kept = getattr(sol, "kept", None)
        said = kept.describe() if kept is not None else "not every field"
        warnings.warn(f"{what}: {', '.join(missing)} not written: the solve kept {said} "
                      "(keep= of kelvinnet.solve)", stacklevel=3)


# -- npz + CSV ---------------------------------------------------------------------------
def save(sol, path, fields: bool = False, units: dict[str, str] | None = None) -> tuple[Path, Path]:
    """See :meth:`kelvinnet.Solution.save`."""
    path = Path(path)
    base = path.with_suffix("") if path.suffix in (".npz", ".csv") else path
    # base + suffix, not with_suffix: "run.v2" must give "run.v2.npz", not "run.npz"
    named = lambda suffix: base.with_name(base.name + suffix)  # noqa: E731
    npz, series = named(".npz"), named(".csv")
    control = getattr(sol, "control", "")
    geo = _geometry(sol)
    arrays = dict(t=sol.t, response=sol.response, load=sol.load,
                  method=np.str_(sol.method), scene=np.str_(sol.scene_summary),
                  control=np.str_(control), stats=np.str_(json.dumps(_stats(sol), default=str)))
    for name in ("displacement", "strain", "stress"):
        if getattr(sol, name) is not None:
            arrays[name] = np.asarray(getattr(sol, name))
    times, knodes, klinks, full = _kept(sol)
    if not full:  # which output times, nodes and links the fields are at
        arrays.update(kept_times=times, kept_nodes=knodes, kept_links=klinks,
                      kept=np.str_(sol.kept.describe()))
    velocity = getattr(sol, "velocity", None)
    if velocity is not None:
        arrays["velocity"] = velocity
    reactions = getattr(sol, "reactions", None)
    for key in ("responses", "reactions", "reaction_dofs"):
        if getattr(sol, key, None) is not None:
            arrays[key] = getattr(sol, key)
    controls = tuple(getattr(sol, "controls", ()) or ())
    if controls:
        arrays["controls"] = np.array(controls, dtype=np.str_)
    grouped = np.ndim(sol.load) == 2
    if geo is not None:
        arrays.update(geo)

    def write_npz(tmp: Path) -> None:
        with open(tmp, "wb") as fh:  # a file object: numpy must not append ".npz"
            np.savez_compressed(fh, **arrays)

    first_load = np.asarray(sol.load)[:, 0] if grouped else sol.load
    items = [(npz, write_npz),
             (series, _write_csv(["t", "load", "response"], [sol.t, first_load, sol.response]))]
    rows = [(series.name, c, COLUMNS[c][0] + (" (of load group 0)" if grouped and c != "t"
                                              else ""), unit(c, control, units))
            for c in ("t", "load", "response")]
    if grouped:  # every group's load and response, one row per time and group
        n_t, n_g = np.shape(sol.load)
        group_csv = named(".groups.csv")
        items.append((group_csv, _write_csv(
            ["t", "group", "load", "response"],
            [np.repeat(sol.t, n_g), np.tile(np.arange(n_g), n_t),
             np.asarray(sol.load).reshape(-1), np.asarray(sol.responses).reshape(-1)])))
        by_group = "; by the group's control: " + ", ".join(
            f"{g}: {c}" for g, c in enumerate(controls))
        rows += [(group_csv.name, c, COLUMNS[c][0] + (by_group if c in ("load", "response")
                                                       else ""),
                  unit(c, "" if c in ("load", "response") else control, units))
                 for c in ("t", "group", "load", "response")]
    if fields:
        geo = _require_geometry(sol, "save(fields=True)")
        t_f = sol.t[times]
        n_t = t_f.size
        missing = []
        if sol.displacement is not None:
            _, n, dim = sol.displacement.shape
            X = geo["positions"][knodes]
            node_cols = ["t", "node", *AXES[:dim], *(f"u_{c}" for c in AXES[:dim])]
            node_data = [np.repeat(t_f, n), np.tile(knodes, n_t), *np.tile(X, (n_t, 1)).T,
                         *np.asarray(sol.displacement).reshape(-1, dim).T]
            if velocity is not None:
                node_cols += [f"v_{c}" for c in AXES[:dim]]
                v = np.asarray(velocity) if not full else np.asarray(velocity)[times][:, knodes]
                node_data += list(v.reshape(-1, dim).T)
            nodes_csv = named(".nodes.csv")
            items.append((nodes_csv, _write_csv(node_cols, node_data)))
            rows += [(nodes_csv.name, c, COLUMNS[c][0], unit(c, control, units))
                     for c in node_cols]
        else:
            missing.append(named(".nodes.csv").name)
        if sol.strain is not None:
            m = sol.strain.shape[1]
            ends = geo["links"][klinks]
            link_cols = ["t", "link", "a", "b", "strain", "stress"]
            link_data = [np.repeat(t_f, m), np.tile(klinks, n_t), np.tile(ends[:, 0], n_t),
                         np.tile(ends[:, 1], n_t), np.asarray(sol.strain).reshape(-1),
                         np.asarray(sol.stress).reshape(-1)]
            links_csv = named(".links.csv")
            items.append((links_csv, _write_csv(link_cols, link_data)))
            rows += [(links_csv.name, c, COLUMNS[c][0], unit(c, control, units))
                     for c in link_cols]
        else:
            missing.append(named(".links.csv").name)
        _say_not_kept(sol, "save(fields=True)", missing)
        if reactions is not None:
            held = np.asarray(sol.reaction_dofs)
            k = held.shape[0]
            react_cols = ["t", "node", "axis", "reaction"]
            react_csv = named(".reactions.csv")
            n_all = sol.t.size  # reactions are kept at every output, whatever keep= says
            items.append((react_csv, _write_csv(react_cols, [
                np.repeat(sol.t, k), np.tile(held[:, 0], n_all), np.tile(held[:, 1], n_all),
                np.asarray(reactions).reshape(-1)])))
            rows += [(react_csv.name, c, COLUMNS[c][0], unit(c, control, units))
                     for c in react_cols]
    items.append((named(".columns.csv"), _write_column_table(rows)))
    atomic_write(items)
    return npz, series


def load_npz(path) -> dict:
    """Read back what :func:`save` wrote (a dict of arrays, ``stats`` as a dict)."""
    with np.load(Path(path), allow_pickle=False) as f:
        out = {k: f[k] for k in f.files}
    out["stats"] = json.loads(str(out["stats"]))
    return out


# -- ParaView: one .vtu per output time, a .pvd index ------------------------------------
def _b64(a: np.ndarray) -> str:
    raw = np.ascontiguousarray(a).tobytes()
    return base64.b64encode(np.array([len(raw)], dtype="<u8").tobytes() + raw).decode()


_VTK_TYPE = {np.dtype("<f8"): "Float64", np.dtype("<i8"): "Int64", np.dtype("uint8"): "UInt8",
             np.dtype("<i4"): "Int32"}


def _array(name: str | None, a: np.ndarray, components: int = 1) -> str:
    a = np.asarray(a)
    a = a.astype(a.dtype.newbyteorder("<")) if a.dtype.byteorder == ">" else a
    named = f" Name={quoteattr(name)}" if name else ""
    # scalars without NumberOfComponents: readers then return them one-dimensional
    comps = f' NumberOfComponents="{components}"' if components > 1 else ""
    return (f'<DataArray type="{_VTK_TYPE[a.dtype]}"{named}{comps} '
            f'format="binary">{_b64(a)}</DataArray>\n')


def _pad3(a: np.ndarray) -> np.ndarray:
    a = np.asarray(a, dtype="<f8")
    return np.concatenate([a, np.zeros(a.shape[:-1] + (3 - a.shape[-1],))], axis=-1)


def save_vtk(sol, directory, name: str = "solution") -> Path:
    """See :meth:`kelvinnet.Solution.save_vtk`."""
    geo = _require_geometry(sol, "save_vtk")
    if not isinstance(name, str) or not name or Path(name).name != name:
        raise ValueError(f"name must be a plain file name stem, got {name!r}")
    directory = Path(directory)
    times, knodes, klinks, full = _kept(sol)
    disp_k, strain_k, stress_k = sol.displacement, sol.strain, sol.stress
    if disp_k is None and strain_k is None:
        raise ValueError("save_vtk: this Solution holds no field to write: the solve kept "
                         f"{sol.kept.describe() if sol.kept is not None else 'none'} "
                         "(keep= of kelvinnet.solve)")
    _say_not_kept(sol, "save_vtk", [name for name, f in (("displacement", disp_k),
                                                          ("strain and stress", strain_k))
                                    if f is None])
    X = _pad3(geo["positions"])
    links = np.asarray(geo["links"], dtype="<i8")
    m = links.shape[0]
    cells = (_array("connectivity", links.reshape(-1))
             + _array("offsets", 2 * np.arange(1, m + 1, dtype="<i8"))
             + _array("types", np.full(m, 3, dtype=np.uint8)))  # VTK_LINE
    fixed = np.asarray(geo["fixed"]).sum(axis=1).astype("<i4")
    loaded = np.zeros(X.shape[0], dtype="<i4")
    loaded[geo["loaded"]] = 1
    static = (f'<Points>\n{_array(None, X, 3)}</Points>\n<Cells>\n{cells}</Cells>\n')
    velocity = getattr(sol, "velocity", None)
    reaction = None
    if getattr(sol, "reactions", None) is not None:
        held = np.asarray(sol.reaction_dofs)
        reaction = np.zeros((sol.t.size, X.shape[0], 3))
        reaction[:, held[:, 0], held[:, 1]] = sol.reactions
    width = max(4, len(str(sol.t.size - 1)))
    files = [f"{name}_{k:0{width}d}.vtu" for k in times]

    def spread(values: np.ndarray, where: np.ndarray, n: int) -> np.ndarray:
        """Kept values at their nodes or links; NaN (absent) at the others."""
        if full:
            return np.asarray(values, dtype="<f8")
        out = np.full((n,) + np.shape(values)[1:], np.nan)
        out[where] = values
        return out

    def piece(k: int) -> Callable[[Path], None]:
        def write(tmp: Path) -> None:
            point = ""
            if disp_k is not None:
                point += _array("displacement", _pad3(spread(disp_k[k], knodes, X.shape[0])), 3)
            if velocity is not None:  # kept like the displacements (keep=)
                v = velocity[times[k]] if full else spread(velocity[k], knodes, X.shape[0])
                point += _array("velocity", _pad3(v), 3)
            point += _array("fixed", fixed) + _array("loaded", loaded)
            if reaction is not None:
                point += _array("reaction", np.asarray(reaction[times[k]], dtype="<f8"), 3)
            cell = ""
            if strain_k is not None:
                cell = (_array("strain", spread(strain_k[k], klinks, m))
                        + _array("stress", spread(stress_k[k], klinks, m)))
            with open(tmp, "w") as fh:
                fh.write('<?xml version="1.0"?>\n<VTKFile type="UnstructuredGrid" '
                         'version="1.0" byte_order="LittleEndian" header_type="UInt64">\n'
                         f'<UnstructuredGrid>\n<Piece NumberOfPoints="{X.shape[0]}" '
                         f'NumberOfCells="{m}">\n{static}<PointData Vectors="displacement">\n'
                         f'{point}</PointData>\n<CellData Scalars="strain">\n{cell}'
                         '</CellData>\n</Piece>\n</UnstructuredGrid>\n</VTKFile>\n')
        return write

    def index(tmp: Path) -> None:
        with open(tmp, "w") as fh:
            fh.write('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" '
                     'byte_order="LittleEndian">\n<Collection>\n')
            for t, f in zip(sol.t[times], files):
                fh.write(f'<DataSet timestep="{float(t)!r}" group="" part="0" '
                         f'file={quoteattr(f)}/>\n')
            fh.write("</Collection>\n</VTKFile>\n")

    pvd = directory / f"{name}.pvd"
    atomic_write([(directory / f, piece(k)) for k, f in enumerate(files)] + [(pvd, index)])
    return pvd


# -- xarray ------------------------------------------------------------------------------
def to_xarray(sol, units: dict[str, str] | None = None):
    """See :meth:`kelvinnet.Solution.to_xarray`."""
    try:
        import xarray as xr
    except ImportError:
        raise ImportError("Solution.to_xarray needs xarray: pip install 'kelvinnet[xarray]'") \
            from None
    control = getattr(sol, "control", "")
    times, knodes, klinks, full = _kept(sol)
    net = getattr(sol, "network", None)
    if net is not None:
        n, dim = net.n_nodes, net.dim
    else:
        n, dim = knodes.size, sol.displacement.shape[2]

    def attrs(col: str, long_name: str | None = None) -> dict:
        return {"long_name": long_name or COLUMNS[col][0], "units": unit(col, control, units)}

    axis = list(AXES[:dim])
    # Every field at every time: on the dimensions time, node, link.  A partial
    # Solution (keep=): on field_time, kept_node, kept_link, whose coordinates say
    # which output times, nodes and links they are.
    ft, fn, fl = ("time", "node", "link") if full else ("field_time", "kept_node", "kept_link")
    data = {"load": (("time",) if np.ndim(sol.load) == 1 else ("time", "group"), sol.load,
                     attrs("load")),
            "response": (("time",), sol.response, attrs("response"))}
    coords = {"time": ("time", sol.t, attrs("t")),
              "node": ("node", np.arange(n), attrs("node")),
              "axis": ("axis", axis, {"long_name": "coordinate axis"})}
    if sol.displacement is not None:
        data["displacement"] = ((ft, fn, "axis"), np.asarray(sol.displacement),
                                attrs("u_x", "nodal displacement"))
    if sol.strain is not None:
        data["strain"] = ((ft, fl), np.asarray(sol.strain), attrs("strain"))
        data["stress"] = ((ft, fl), np.asarray(sol.stress), attrs("stress"))
    if full:
        coords["link"] = ("link", klinks, attrs("link"))
    else:
        coords["field_time"] = ("field_time", sol.t[times], attrs("t", "output time of the fields"))
        coords["kept_node"] = ("kept_node", knodes, attrs("node", "node of the kept fields"))
        coords["kept_link"] = ("kept_link", klinks, attrs("link", "link of the kept fields"))
    extra = {} if full else {"kept": sol.kept.describe()}
    ds = xr.Dataset(data, coords=coords,
                    attrs={"method": sol.method, "scene": sol.scene_summary, "control": control,
                           "stats": json.dumps(_stats(sol), default=str), **extra})
    velocity = getattr(sol, "velocity", None)
    if velocity is not None:
        ds["velocity"] = ((ft, fn, "axis"), np.asarray(velocity),
                          attrs("v_x", "nodal velocity"))
    if np.ndim(sol.load) == 2:
        ds["responses"] = (("time", "group"), sol.responses, attrs("response"))
    if getattr(sol, "reactions", None) is not None:
        ds["reactions"] = (("time", "held"), sol.reactions, attrs("reaction"))
        ds["reaction_dofs"] = (("held", "node_axis"), np.asarray(sol.reaction_dofs),
                               {"long_name": "(node, axis) of each held degree of freedom",
                                "units": "1"})
    geo = _geometry(sol)
    if geo is not None:
        ds["position"] = (("node", "axis"), geo["positions"], attrs("x", "reference position"))
        ds["link_nodes"] = (("link", "end"), geo["links"],
                            {"long_name": "the two nodes of each link", "units": "1"})
        ds = ds.assign_coords(end=("end", ["a", "b"]))
        ds["fixed"] = (("node", "axis"), geo["fixed"],
                       {"long_name": "clamped degree of freedom", "units": "1"})
        loaded = np.zeros(n, dtype=bool)
        loaded[geo["loaded"]] = True
        ds["loaded"] = (("node",), loaded, {"long_name": "loaded node", "units": "1"})
        ds["direction"] = (("axis",), geo["direction"],
                           {"long_name": "unit load direction", "units": "1"})
    return ds


def _stats(sol) -> dict:
    """The solve's counters as plain JSON-able data (``SolveStats.as_dict``)."""
    return {} if sol.stats is None else sol.stats.as_dict()
