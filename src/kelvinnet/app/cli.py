"""The ``kelvinnet`` command line: run scenes, reproduce the paper's figures.

    kelvinnet run creep|moduli|hysteresis|strainmap [options]
    kelvinnet run FILE.toml [options]
    kelvinnet paper [--size 20] [--quick] [--out DIR]
    kelvinnet --version

An option that does not apply to the chosen scene is refused by name; an option given
on the command line overrides the scene file's value, and the summary says where every
value came from.  Outputs (CSV tables, PNG figures, the solution's fields,
``summary.json``, and for ``paper`` a Markdown report) are written into a hidden
temporary directory inside the output directory and moved into place only once all of
them exist, so an interrupted or failed run never leaves files that look complete; a
temporary directory left by a killed run is removed by the next run into the same
directory.  Any input or solver error is one line on stderr and exit status 2.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import shutil
import socket
import sys
import tempfile
from dataclasses import fields, replace
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from ..errors import SolverError
from .scenes import (METHOD_OPTIONS, SCENE_OPTIONS, SCENES, Params, SceneResult, parse_keep,
                     read_scene_file, run_custom,
                     run_scene)
from .sweep import WorkerDied, show_progress

__all__ = ["main"]

_EXIT_USAGE = 2
_PARTIAL = ".kelvinnet-partial-"
_OWNER = "kelvinnet-owner.json"


class CliError(ValueError):
    """A command-line input error (reported without a traceback)."""


def _positive_float(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text!r}") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text!r}")
    return v


def _positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not an integer: {text!r}") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text!r}")
    return v


def _keep(text: str):
    try:
        return parse_keep(text, "")
    except ValueError as exc:
        raise argparse.ArgumentTypeError(str(exc).lstrip(": ")) from None


def _out_dir(text: str) -> Path:
    if not text.strip():
        # Path("") is ".": an empty --out (an unset shell variable) would write here.
        raise argparse.ArgumentTypeError("is empty; give a directory (use '.' for the "
                                         "working directory)")
    return Path(text)


def _version() -> str:
    # The installed distribution's version (the package root is above this layer).
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("kelvinnet")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own exit, made a clean exit status 2
        raise CliError(f"{self.prog}: {message}")


#: Command-line flag of every scene option (dest -> flag).
_FLAGS = {"size": "--size", "reading": "--reading", "strain": "--strain",
          "energy": "--energy", "control": "--control", "method": "--method",
          "rtol": "--rtol", "dt": "--dt", "grid": "--grid", "amplitude": "--amplitude",
          "period": "--period", "cycles": "--cycles", "omegas": "--omega",
          "quick": "--quick", "workers": "--workers", "scheduler": "--scheduler",
          "keep": "--keep"}
_SOLVER = {"method", "rtol", "dt", "grid", "keep"}
_SWEEP = {"workers", "scheduler"}
#: The options each scene uses; any other given option is refused by name.
APPLIES: dict[str, set[str]] = {k: set(v) & set(_FLAGS) for k, v in SCENE_OPTIONS.items()}
APPLIES["moduli"] |= _SWEEP
APPLIES["custom"] = set(_SOLVER)
# the paper draws the strain map (every field at its peak): it keeps every field
APPLIES["paper"] = set().union(*(APPLIES[k] for k in SCENES)) - {"keep"}
_WHY = {
    "control": "only the moduli and creep scenes have a choice of drive (hysteresis and "
               "the strain map are force-controlled; any other displacement-controlled "
               "scene is a scene file with control = \"displacement\")",
    "omegas": "only the moduli scene has frequencies",
    "period": "only the hysteresis and strain-map scenes have a period",
    "cycles": "only the hysteresis and strain-map scenes have cycles",
    "amplitude": "only the creep scene's load is free (the moduli are linear, the "
                 "hysteresis force has the paper's slope: set --period)",
    "keep": "only the creep and hysteresis scenes and custom scene files choose what to "
            "keep (the strain map and the paper draw every field; the moduli sweep keeps "
            "its own)",
    "workers": "only the moduli sweep runs in parallel",
    "scheduler": "only the moduli sweep runs in parallel",
}


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--out", type=_out_dir, default=None,
                        help="output directory (default ./kelvinnet-<scene>)")
    common.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    common.add_argument("--quiet", action="store_true", help="no progress bars or status lines")
    common.add_argument("--workers", type=int, default=None,
                        help="local worker processes for sweeps (1: serial; default 2)")
    common.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="run sweeps on the Dask scheduler at ADDRESS (tcp://host:port)")
    opts = argparse.ArgumentParser(add_help=False)
    opts.add_argument("--size", type=_positive_int, default=None,
                      help="lattice side n (n x n lattice; the paper: 20)")
    opts.add_argument("--reading", choices=["3^n", "3n"], default=None,
                      help="spectrum: tau_n = 3^n (default) or the literal 3n")
    opts.add_argument("--strain", choices=["linear", "green", "stretch"], default=None)
    opts.add_argument("--energy", default=None, help="elastic law: quadratic or fung")
    opts.add_argument("--control", choices=["force", "displacement"], default=None,
                      help="moduli: drive of the device (default displacement)")
    opts.add_argument("--method", default=None,
                      help="solver: ida (default), volterra (needs --dt), recursion, reduced")
    opts.add_argument("--rtol", type=_positive_float, default=None,
                      help="tolerance of the adaptive methods (ida, reduced)")
    opts.add_argument("--dt", type=_positive_float, default=None,
                      help="step of the fixed-step methods (volterra, recursion)")
    opts.add_argument("--grid", choices=["uniform", "geometric"], default=None,
                      help="volterra: uniform steps, or growing from each breakpoint")
    opts.add_argument("--amplitude", type=float, default=None,
                      help="creep: force per loaded node")
    opts.add_argument("--period", type=_positive_float, default=None,
                      help="hysteresis / strain map: triangle period (s)")
    opts.add_argument("--cycles", type=_positive_int, default=None,
                      help="hysteresis / strain map: cycles")
    opts.add_argument("--omega", dest="omegas", type=_positive_float, action="append",
                      default=None, help="moduli: angular frequency (rad/s); repeatable")
    opts.add_argument("--quick", action="store_true", default=None,
                      help="fewer frequencies and samples")
    opts.add_argument("--keep", type=_keep, default=None, metavar="WHAT",
                      help="what the solve keeps: all (default), response, or "
                           "'times=0,40;nodes=3,7;links=0-5;path=DIR' (docs/cli.md)")

    p = _Parser(prog="kelvinnet", description="Quasi-linear viscoelastic networks of "
                "modified Kelvin devices: scenes, sweeps and the paper's figures.")
    p.add_argument("--version", action="version", version=f"kelvinnet {_version()}")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", parents=[common, opts],
                         help="run a built-in scene or a scene file",
                         description=f"SCENE is one of {', '.join(SCENES)} or a .toml file "
                         "(see docs/cli.md).")
    run.add_argument("scene", metavar="SCENE")
    sub.add_parser("paper", parents=[common, opts],
                   help="reproduce the paper's Figures 2 and 3 with data and a report")
    sub.add_parser("bench", help="work-precision benchmark (kelvinnet bench --help)",
                   add_help=False)
    sub.add_parser("crosscheck", help="IDA against Richardson-extrapolated Volterra "
                   "(kelvinnet crosscheck --help)", add_help=False)
    return p


def _given(args: argparse.Namespace) -> dict[str, Any]:
    """The scene options given on the command line (argparse defaults are None)."""
    out = {k: getattr(args, k) for k in _FLAGS if getattr(args, k, None) is not None}
    if "omegas" in out:
        out["omegas"] = tuple(out["omegas"])
    return out


def _refuse_inapplicable(given: dict[str, Any], kind: str, label: str) -> None:
    for name in given:
        if name not in APPLIES[kind]:
            why = _WHY.get(name)
            if kind == "custom":
                why = ("a scene file gives its own network, material and load; the command "
                       "line may override only --method, --rtol, --dt, --grid, --keep")
            raise CliError(f"{_FLAGS[name]} does not apply to {label}" + (f": {why}" if why
                                                                          else ""))


#: What an option left at ``None`` means, per scene (for the summary).
_NONE_MEANS = {
    "strain": {"creep": "linear", "moduli": "linear", "hysteresis": "green",
               "strainmap": "green",
               "paper": "linear (creep), green (hysteresis, strain map)"},
    "rtol": {"moduli": 1e-10, "paper": "1e-10 (moduli), 1e-8 (creep, hysteresis)",
             "creep": 1e-8, "hysteresis": 1e-8, "strainmap": 1e-8},
    "amplitude": "6e-4 / static compliance (force control), 6e-4 (displacement control)",
    "control": {"creep": "force", "moduli": "displacement",
                "paper": "displacement (the moduli device; creep is force-controlled)"},
    "omegas": "log sweep 1e-4 ... 1e1 rad/s and the paper's 0.5-6 Hz",
    "grid": "uniform",
}


def _sources(final: dict[str, Any], cli: set[str], file: set[str],
             kind: str = "custom") -> dict[str, dict]:
    out = {}
    for k, v in final.items():
        if v is None and k in _NONE_MEANS:
            means = _NONE_MEANS[k]
            v = means.get(kind, None) if isinstance(means, dict) else means
        out[k] = {"value": v, "from": "command line" if k in cli else
                  "scene file" if k in file else "default"}
    return out


def _builtin_params(kind: str, given: dict[str, Any], base: Params | None,
                    file_keys: frozenset = frozenset()) -> tuple[Params, dict]:
    scene_given = {k: v for k, v in given.items() if k not in _SWEEP}
    try:
        params = replace(base or Params(), **scene_given)
    except ValueError as exc:
        raise CliError(str(exc)) from None
    used = APPLIES[kind] - _SWEEP
    final = {f.name: getattr(params, f.name) for f in fields(params) if f.name in used}
    if final.get("dt") is None:
        final.pop("dt", None)
        final.pop("grid", None)
    if "rtol" not in METHOD_OPTIONS[params.method]:
        final.pop("rtol", None)
    return params, _sources(final, set(scene_given), set(file_keys), kind)


def _workers(args) -> int:
    return 2 if args.workers is None else args.workers


def _client(args):
    """Sweeps run on a Dask cluster when an address is given."""
    if args.scheduler is None:
        return None
    try:
        from dask.distributed import Client
    except ImportError:
        raise CliError("--scheduler needs the optional extra: pip install 'kelvinnet[dask]'") from None
    try:
        return Client(args.scheduler, timeout="10s")
    except (OSError, TimeoutError) as exc:
        raise CliError(f"cannot reach the Dask scheduler at {args.scheduler}: {exc}") from None


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's live process
        return True
    return True


def clean_stale_partials(outdir: Path) -> list[Path]:
    """Remove temporary directories of killed runs from ``outdir``.

    Only directories this command made (the ``.kelvinnet-partial-`` prefix and an owner
    file naming this host and a process id) and only when that process no longer
    exists; anything else is left alone.  Returns the removed directories.
    """
    removed = []
    for d in sorted(outdir.glob(_PARTIAL + "*")):
        try:
            owner = json.loads((d / _OWNER).read_text())
            pid, host = int(owner["pid"]), str(owner["host"])
        except (OSError, ValueError, KeyError, TypeError):
            continue  # not ours, or still being set up
        if d.is_symlink() or not d.is_dir() or host != socket.gethostname() \
                or _pid_alive(pid):
            continue
        shutil.rmtree(d, ignore_errors=True)
        removed.append(d)
    return removed


class _Staging:
    """A temporary directory inside ``outdir`` whose files are moved in on success."""

    def __init__(self, outdir: Path):
        self.outdir = outdir
        self.cleaned: list[Path] = []

    def __enter__(self) -> Path:
        if self.outdir.exists() and not self.outdir.is_dir():
            raise CliError(f"output directory {self.outdir} exists and is not a directory")
        try:
            self.outdir.mkdir(parents=True, exist_ok=True)
            self.cleaned = clean_stale_partials(self.outdir)
            self.tmp = Path(tempfile.mkdtemp(prefix=_PARTIAL, dir=self.outdir))
            (self.tmp / _OWNER).write_text(json.dumps({"pid": os.getpid(),
                                                       "host": socket.gethostname()}))
        except OSError as exc:
            raise CliError(f"cannot write to output directory {self.outdir}: "
                           f"{exc.strerror or exc}") from None
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                (self.tmp / _OWNER).unlink()
                for f in sorted(self.tmp.iterdir()):
                    os.replace(f, self.outdir / f.name)
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)


@contextlib.contextmanager
def _writing(outdir: Path, name: str):
    """An ``OSError`` while writing ``name`` (a full disk, a quota) names the file."""
    try:
        yield
    except OSError as exc:
        raise CliError(f"cannot write {outdir / name}: {exc.strerror or exc}") from None


def _write_tables(res: SceneResult, d: Path, outdir: Path) -> list[str]:
    names = []
    from ..export import column_rows, write_column_table

    sol = res.data.get("solution")
    control = res.data.get("control") or (sol.control if sol is not None else "")
    for name, (cols, data) in res.tables.items():
        with _writing(outdir, f"{name}.csv"):
            np.savetxt(d / f"{name}.csv", data, delimiter=",", header=",".join(cols),
                       comments="", fmt="%.17g")
            # the same column names as Solution.save, each with its meaning and unit
            write_column_table(d / f"{name}.columns.csv",
                               column_rows(f"{name}.csv", list(cols), control))
        names += [f"{name}.csv", f"{name}.columns.csv"]
    return names


def _write_solution(res: SceneResult, d: Path, outdir: Path) -> list[str]:
    """Per-node and per-link fields of the scene's solution (``Solution.save``)."""
    sol = res.data.get("solution")
    if sol is None:
        return []
    with _writing(outdir, "solution.npz"):
        written = sol.save(d / "solution")
    return [Path(w).name for w in written]


def _figures(res_list: list[SceneResult], d: Path, outdir: Path, args,
             extra=None) -> list[str]:
    try:
        from . import figures
    except ImportError as exc:
        _status(args, f"kelvinnet: no figures: {exc} (pip install 'kelvinnet[plot]')")
        return []
    names = []
    for res in res_list:
        for name, fn in figures.SCENE_FIGURES[res.name]:
            with _writing(outdir, f"{name}.png"):
                names.append(fn(res, d / f"{name}.png").name)
    return names


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


def _status(args, msg: str) -> None:
    if not args.quiet:
        print(msg, file=sys.stderr)


def _write_summary(tmp: Path, outdir: Path, summary: dict) -> None:
    with _writing(outdir, "summary.json"):
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, default=_jsonable))


def _cmd_run(args) -> dict:
    target = args.scene
    given = _given(args)
    client = None
    if target.endswith(".toml"):
        sf = read_scene_file(target)
        label = f"scene file {target} (scene {sf.kind!r})"
        _refuse_inapplicable(given, sf.kind, label)
        if sf.kind == "custom":
            cs = sf.custom
            solver = replace(cs.solver, **given)
            try:
                solver.check()
            except ValueError as exc:
                raise CliError(f"{target} with the command line's "
                               f"{', '.join(_FLAGS[k] for k in given) or 'options'}: "
                               f"{exc}") from None
            cs = replace(cs, solver=solver)
            final = {"method": solver.method, **solver.given()}
            options = _sources(final, set(given), set(sf.keys))
            compute = lambda: run_custom(cs)  # noqa: E731
        else:
            params, options = _builtin_params(sf.kind, given, sf.params, sf.keys)
            compute = lambda: run_scene(sf.kind, params, _workers(args),  # noqa: E731
                                        client, show_progress(args.quiet))
        name = Path(target).stem
    elif target in SCENES:
        kind, name = target, target
        _refuse_inapplicable(given, kind, f"scene {kind!r}")
        if kind == "moduli" and (args.strain not in (None, "linear")
                                 or args.energy not in (None, "quadratic")):
            # E', E'' of a QLV scene are amplitude-dependent: not the analytic moduli.
            raise CliError("moduli are extracted from linear scenes only: "
                           "--strain linear and --energy quadratic")
        params, options = _builtin_params(kind, given, None)
        compute = lambda: run_scene(kind, params, _workers(args), client,  # noqa: E731
                                    show_progress(args.quiet))
    else:
        raise CliError(f"unknown scene {target!r}; choose one of {', '.join(SCENES)} "
                       "or give a .toml file")
    outdir = args.out or Path(f"kelvinnet-{name}")
    with _Staging(outdir) as tmp:
        client = _client(args)
        try:
            _status(args, f"kelvinnet: running {name} ...")
            try:
                res = compute()
            except ValueError as exc:  # kn.solve checked keep against the output times
                if not str(exc).startswith("keep"):
                    raise
                source = "--keep" if "keep" in given else f"{target}: key 'keep'"
                why = str(exc).removeprefix("keep: ").removeprefix("keep ")
                raise CliError(f"kelvinnet: error: {source}: {why}") from None
        finally:
            if client is not None:
                client.close()
        files = _write_tables(res, tmp, outdir)
        files += _write_solution(res, tmp, outdir)
        files += _figures([res], tmp, outdir, args)
        summary = {"scene": name, "kind": res.name, "outdir": str(outdir),
                   "files": files + ["summary.json"], "options": options,
                   "numbers": res.numbers, "notes": res.notes}
        _write_summary(tmp, outdir, summary)
    return summary


def _cmd_paper(args) -> dict:
    try:
        from . import figures  # noqa: F401  (the paper is its figures: refuse up front)
    except ImportError as exc:
        raise CliError(f"kelvinnet paper draws figures and needs matplotlib ({exc}): "
                       "pip install 'kelvinnet[plot]'") from None
    from tqdm import tqdm

    given = _given(args)
    _refuse_inapplicable(given, "paper", "kelvinnet paper")
    params, options = _builtin_params("paper", given, None)
    outdir = args.out or Path("kelvinnet-paper")
    results: list[SceneResult] = []
    with _Staging(outdir) as tmp:
        client = _client(args)
        try:
            stages = ["moduli", "creep", "strainmap"]  # strainmap's run also gives the loop
            bar = tqdm(stages, desc="paper", disable=not show_progress(args.quiet),
                       file=sys.stderr, leave=False)
            for name in bar:
                bar.set_postfix_str(name)
                # --control drives the moduli device; the paper's creep is under force.
                stage = replace(params, control=None) if name == "creep" else params
                results.append(run_scene(name, stage, _workers(args), client,
                                         show_progress(args.quiet)))
        finally:
            if client is not None:
                client.close()
        moduli, creep, smap = results
        files = []
        for res in results:
            files += _write_tables(res, tmp, outdir)
        files += _figures(results, tmp, outdir, args)
        numbers = {r.name if r.name != "strainmap" else "hysteresis_strainmap": r.numbers
                   for r in results}
        with _writing(outdir, "report.md"):
            (tmp / "report.md").write_text(_report(params, moduli, creep, smap))
        files.append("report.md")
        summary = {"scene": "paper", "outdir": str(outdir), "files": files + ["summary.json"],
                   "options": options, "numbers": numbers,
                   "notes": [n for r in results for n in r.notes]}
        _write_summary(tmp, outdir, summary)
    return summary


def _fmt(x) -> str:
    return f"{x:.4g}" if isinstance(x, float) else str(x)


def _link_classes(smap: SceneResult) -> str:
    """Median strain of the vertical, diagonal and horizontal links, and the extremes."""
    X, links, e = smap.data["positions"], smap.data["links"], smap.data["strain"]
    D = X[links[:, 1]] - X[links[:, 0]]
    classes = {"vertical": (D[:, 0] == 0), "diagonal": (D[:, 0] != 0) & (D[:, 1] != 0),
               "horizontal": (D[:, 1] == 0)}
    parts = [f"{name} links median {np.median(e[m]):.3g} (range {e[m].min():.3g} ... "
             f"{e[m].max():.3g})" for name, m in classes.items() if m.any()]
    i = int(np.argmax(e))
    a, b = X[links[i, 0]], X[links[i, 1]]
    return (", ".join(parts) + f"; the largest strain is on the link from ({a[0]:g}, "
            f"{a[1]:g}) to ({b[0]:g}, {b[1]:g}) (reference positions)")


def _report(p: Params, moduli: SceneResult, creep: SceneResult, smap: SceneResult) -> str:
    m, c, h = moduli.numbers, creep.numbers, smap.numbers
    spec = p.spectrum()
    lines = [
        "# kelvinnet: the paper's Figures 2 and 3",
        "",
        f"Spectrum: N = {spec.n_arms}, tau_n = {', '.join(f'{t:g}' for t in spec.taus)} s "
        f"(reading '{p.reading}'), gamma0 = {spec.gamma0:g}, equal gamma_n, K~ = "
        f"{spec.modulus:g}. Lattice {p.size} x {p.size} (six neighbours; bottom row clamped, "
        f"the same force on every top node along +y). Solver: {p.method}.",
        "",
        "## Figure 2 (left): storage and loss moduli",
        "",
        "![moduli](fig2_moduli.png)",
        "",
        f"What to see: the time-domain moduli of the device (circles, squares) lie on the exact "
        f"curves over {m['omega_min']:.3g} ... {m['omega_max']:.3g} rad/s, and the lattice's "
        f"(crosses, scaled by its static compliance) on the same curves; E'' is flat between "
        f"the spectrum's outer rates, {m['loss_band_rad_s'][0]:.3g} ... "
        f"{m['loss_band_rad_s'][1]:.3g} rad/s, where it stays within "
        f"{m['loss_band_min']:.3g} ... {m['loss_band_max']:.3g} (+-"
        f"{100 * m['loss_band_half_spread']:.1f} % about its middle), and falls off outside. "
        "The paper's 0.5-6 Hz (green band) lies above 1/tau_1: there E' is near K~ and "
        "E'' small. The right panel is the relative error of every run.",
        "",
        f"- device under {m['device_control']} control, {m['runs']} time-domain runs "
        f"(rtol {m['rtol']:g}), omega {m['omega_min']:.3g} ... {m['omega_max']:.3g} rad/s",
        f"- max relative error against the exact E', E'' over 1e-4 ... 1e1 rad/s: "
        f"**{m['max_rel_err_1e-4_to_1e1']:.2e}** (whole sweep: E' {m['max_rel_err_storage']:.2e},"
        f" E'' {m['max_rel_err_loss']:.2e})",
        f"- {m['lattice']} lattice (linear strain, force control): loss tangent against the "
        f"device's, max relative error **{m['lattice_max_rel_err_tan_delta']:.2e}**; its "
        f"modulus times the static compliance c = {m['lattice_static_compliance']:.6g} against "
        f"the device's: {m['lattice_max_rel_err_scaled_modulus']:.2e}",
        "",
        "Data: `moduli_device.csv`, `moduli_lattice.csv`.",
        "",
        "## Figure 2 (right): creep and recovery",
        "",
        "![creep](fig2_creep.png)",
        "",
        f"What to see: at rest before the load, a jump from zero to "
        f"{c['instantaneous_deformation']:.3g} when the force comes on at t = 0, delayed creep "
        f"to {c['deformation_before_unload']:.3g} at 40 s, a jump down by the same elastic "
        f"amount when it is removed, and delayed recovery towards zero; the run's markers lie "
        f"on the exact curve.",
        "",
        f"- force per top node {c['force_per_node']:.6g} for 0 <= t < 40 s, then 0 to 80 s "
        f"({c['strain']} strain)",
        f"- instantaneous deformation {c['instantaneous_deformation']:.4g} (the paper: about "
        f"6e-4); before unloading {c['deformation_before_unload']:.4g}; just after "
        f"{c['deformation_after_unload']:.4g}; at 80 s {c['final_deformation']:.4g}",
    ]
    if "max_rel_err_vs_exact" in c:
        lines.append(f"- max relative error against the exact creep response "
                     f"u = F c K~ [J(t) - J(t - 40) H(t - 40)]: **{c['max_rel_err_vs_exact']:.2e}**")
    e_last, a_last = h["energy_per_cycle"][-1], h["loop_area"][-1]
    lines += [
        "",
        "Data: `creep.csv`.",
        "",
        "## Figure 3 (left): hysteresis",
        "",
        "![hysteresis](fig3_hysteresis.png)",
        "",
        f"What to see: left, the force (grey) rising and falling as a tension-only triangle "
        f"and the deformation following it with a lag and creeping upwards from cycle to "
        f"cycle; right, the loops the same data draw in the (u, F) plane: open, run "
        f"clockwise (the body dissipates), drifting to larger u as the lattice creeps under "
        f"the mean force. At period {h['period_s']:g} s the spectrum's loss tangent is "
        f"{h['tan_delta_at_2pi_over_period']:.3f}. The area of the last loop times the "
        f"{h['n_top']} top nodes is {a_last:.6g}; the work of the top forces over that cycle "
        f"is {e_last:.6g}.",
        "",
        f"- tension-only triangle force, slope 1/(2 pi), period {h['period_s']:g} s, peak "
        f"{h['peak_force_per_node']:.4g} per node, {h['cycles']} cycles, {h['strain']} strain",
        "",
        "| cycle | work per cycle (n_top int F du) | loop area x n_top | relative difference "
        "| drift of u over the cycle |",
        "|---|---|---|---|---|",
    ]
    for k, (e, a, d) in enumerate(zip(h["energy_per_cycle"], h["loop_area"],
                                      h["drift_per_cycle"]), start=1):
        lines.append(f"| {k} | {e:.6g} | {a:.6g} | {abs(a / e - 1):.2e} | {d:.4g} |")
    lines += [
        "",
        "Data: `hysteresis.csv`, `hysteresis_cycles.csv`.",
        "",
        "## Figure 3 (right): strain map",
        "",
        "![strain map](fig3_strainmap.png)",
        "",
        f"What to see: every link of the deformed lattice coloured by its strain at "
        f"t = {h['t_s']:g} s (peak force {h['force_per_node']:.4g} per top node) on a "
        f"sequential scale over the data's range {h['strain_min']:.3g} ... "
        f"{h['strain_max']:.3g}: {_link_classes(smap)}. The lattice is drawn at true scale "
        "in its deformed state: at this force it is stretched far beyond small strain.",
        "",
        "Data: `strainmap.csv`.",
        "",
        "## Choices made where the paper is silent",
        "",
    ]
    lines += [f"- {n}" for r in (moduli, creep, smap) for n in r.notes]
    return "\n".join(lines) + "\n"


def _print_summary(args, summary: dict) -> None:
    if args.json:
        print(json.dumps(summary, indent=2, default=_jsonable))
        return
    print(f"kelvinnet: wrote {len(summary['files'])} files to {summary['outdir']}")
    for key, o in summary.get("options", {}).items():
        value = ",".join(f"{v:g}" for v in o["value"]) if isinstance(o["value"], tuple) \
            else o["value"]
        print(f"  option {key} = {value} ({o['from']})")
    numbers = summary["numbers"]
    flat = numbers if summary["scene"] != "paper" else {
        f"{k}.{kk}": vv for k, v in numbers.items() for kk, vv in v.items()}
    for key, value in flat.items():
        if isinstance(value, (float, int)) and not isinstance(value, bool):
            print(f"  {key}: {_fmt(value)}")


def _source_checkout() -> Path | None:
    """The source checkout holding ``benchmarks/``: the one this package was imported
    from (an editable install), else the current directory or one of its parents."""
    here = Path(__file__).resolve().parents[3]  # src/kelvinnet/app/cli.py -> checkout
    cwd = Path.cwd().resolve()
    for root in (here, cwd, *cwd.parents):
        if (root / "benchmarks" / "harness.py").is_file() and (root / "pyproject.toml").is_file():
            return root
    return None


def _bench(argv: list[str]) -> int:
    """``kelvinnet bench``: the work-precision benchmark lives in the source checkout
    (``benchmarks/``, ``python -m benchmarks``), not in the installed package."""
    root = _source_checkout()
    if root is None:
        print("kelvinnet bench: the benchmark lives in the source checkout (benchmarks/, run "
              "`python -m benchmarks` there); none found here or above", file=sys.stderr)
        return _EXIT_USAGE
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    from benchmarks.harness import bench_main
    return bench_main(argv)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``kelvinnet`` console script; returns the exit status."""
    argv = list(sys.argv[1:] if argv is None else argv)
    # Subcommands with their own parsers (and their own error handling).
    if argv and argv[0] == "bench":
        return _bench(argv[1:])
    if argv and argv[0] == "crosscheck":
        from ..analysis.crosscheck import main as crosscheck_main
        return crosscheck_main(argv[1:])
    try:
        args = _parser().parse_args(argv)
        summary = _cmd_run(args) if args.command == "run" else _cmd_paper(args)
    except SystemExit as exc:  # --help
        return int(exc.code or 0)
    except KeyboardInterrupt:
        print("kelvinnet: interrupted", file=sys.stderr)
        return 130
    except (ValueError, SolverError, OSError, WorkerDied) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if not msg.startswith("kelvinnet"):
            msg = f"kelvinnet: error: {msg}"
        print(msg, file=sys.stderr)
        return _EXIT_USAGE
    _print_summary(args, summary)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
