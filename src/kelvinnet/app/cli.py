"""The ``kelvinnet`` command line: run scenes, reproduce the paper's figures.

    kelvinnet run creep|moduli|hysteresis|strainmap [options]
    kelvinnet run FILE.toml [options]
    kelvinnet paper [--size 20] [--quick] [--out DIR]

Outputs (CSV tables, PNG figures, ``summary.json``, and for ``paper`` a Markdown
report) are written into a temporary directory inside the output directory and moved
into place only once all of them exist, so an interrupted or failed run never leaves
files that look complete.  Any input or solver error is one line on stderr and exit
status 2.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from .scenes import SCENES, Params, SceneResult, read_scene_file, run_custom, run_scene
from ..solution import SolverError
from .sweep import show_progress

__all__ = ["main"]

_EXIT_USAGE = 2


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


class _Parser(argparse.ArgumentParser):
    def error(self, message: str):  # argparse's own exit, made a clean exit status 2
        raise CliError(f"{self.prog}: {message}")


def _parser() -> argparse.ArgumentParser:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--out", type=Path, default=None,
                        help="output directory (default ./kelvinnet-<scene>)")
    common.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    common.add_argument("--quiet", action="store_true", help="no progress bars or status lines")
    common.add_argument("--workers", type=int, default=2,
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
                      help="moduli: drive of the device")
    opts.add_argument("--method", default=None, help="solver (default ida)")
    opts.add_argument("--rtol", type=_positive_float, default=None, help="solver tolerance")
    opts.add_argument("--amplitude", type=float, default=None, help="force per loaded node")
    opts.add_argument("--period", type=_positive_float, default=None,
                      help="hysteresis triangle period (s)")
    opts.add_argument("--cycles", type=_positive_int, default=None, help="hysteresis cycles")
    opts.add_argument("--omega", type=_positive_float, action="append", default=None,
                      help="moduli angular frequency (rad/s); repeatable")
    opts.add_argument("--quick", action="store_true", help="fewer frequencies and samples")

    p = _Parser(prog="kelvinnet", description="Quasi-linear viscoelastic networks of "
                "modified Kelvin devices: scenes, sweeps and the paper's figures.")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    run = sub.add_parser("run", parents=[common, opts],
                         help="run a built-in scene or a scene file",
                         description=f"SCENE is one of {', '.join(SCENES)} or a .toml file.")
    run.add_argument("scene", metavar="SCENE")
    sub.add_parser("paper", parents=[common, opts],
                   help="reproduce the paper's Figures 2 and 3 with data and a report")
    sub.add_parser("bench", help="work-precision benchmark (kelvinnet bench --help)",
                   add_help=False)
    sub.add_parser("crosscheck", help="IDA against Richardson-extrapolated Volterra "
                   "(kelvinnet crosscheck --help)", add_help=False)
    return p


def _params(args: argparse.Namespace, base: Params | None = None) -> Params:
    base = base or Params()
    given = {k: getattr(args, k) for k in ("size", "reading", "strain", "energy", "control",
                                           "method", "rtol", "amplitude", "period", "cycles")}
    given = {k: v for k, v in given.items() if v is not None}
    if args.omega:
        given["omegas"] = tuple(args.omega)
    if args.quick:
        given["quick"] = True
    from dataclasses import replace
    return replace(base, **given)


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


class _Staging:
    """A temporary directory inside ``outdir`` whose files are moved in on success."""

    def __init__(self, outdir: Path):
        self.outdir = outdir

    def __enter__(self) -> Path:
        if self.outdir.exists() and not self.outdir.is_dir():
            raise CliError(f"output directory {self.outdir} exists and is not a directory")
        try:
            self.outdir.mkdir(parents=True, exist_ok=True)
            self.tmp = Path(tempfile.mkdtemp(prefix=".kelvinnet-partial-", dir=self.outdir))
        except OSError as exc:
            raise CliError(f"cannot write to output directory {self.outdir}: "
                           f"{exc.strerror or exc}") from None
        return self.tmp

    def __exit__(self, exc_type, exc, tb) -> None:
        try:
            if exc_type is None:
                for f in sorted(self.tmp.iterdir()):
                    os.replace(f, self.outdir / f.name)
        finally:
            shutil.rmtree(self.tmp, ignore_errors=True)


def _write_tables(res: SceneResult, d: Path) -> list[str]:
    names = []
    for name, (cols, data) in res.tables.items():
        np.savetxt(d / f"{name}.csv", data, delimiter=",", header=",".join(cols),
                   comments="", fmt="%.17g")
        names.append(f"{name}.csv")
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


def _cmd_run(args) -> dict:
    target = args.scene
    if target.endswith(".toml"):
        kind, what = read_scene_file(target)
        if kind == "custom":
            compute = lambda: run_custom(what)  # noqa: E731
        else:
            params = _params(args, what)
            compute = lambda: run_scene(kind, params, args.workers, client,  # noqa: E731
                                        show_progress(args.quiet))
        label = Path(target).stem
    elif target in SCENES:
        kind, label = target, target
        if kind == "moduli" and (args.strain not in (None, "linear")
                                 or args.energy not in (None, "quadratic")):
            # E', E'' of a QLV scene are amplitude-dependent: not the analytic moduli.
            raise CliError("moduli are extracted from linear scenes only: "
                           "--strain linear and --energy quadratic")
        params = _params(args)
        compute = lambda: run_scene(kind, params, args.workers, client,  # noqa: E731
                                    show_progress(args.quiet))
    else:
        raise CliError(f"unknown scene {target!r}; choose one of {', '.join(SCENES)} "
                       "or give a .toml file")
    outdir = args.out or Path(f"kelvinnet-{label}")
    from .figures import plot_scene
    client = None
    with _Staging(outdir) as tmp:
        client = _client(args)
        try:
            _status(args, f"kelvinnet: running {label} ...")
            res = compute()
        finally:
            if client is not None:
                client.close()
        files = _write_tables(res, tmp)
        files += [p.name for p in plot_scene(res, tmp)]
        summary = {"scene": label, "kind": res.name, "outdir": str(outdir),
                   "files": files + ["summary.json"], "numbers": res.numbers,
                   "notes": res.notes}
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, default=_jsonable))
    return summary


def _cmd_paper(args) -> dict:
    from tqdm import tqdm

    from .figures import plot_scene
    params = _params(args)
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
                results.append(run_scene(name, params, args.workers, client,
                                         show_progress(args.quiet)))
        finally:
            if client is not None:
                client.close()
        moduli, creep, smap = results
        files = []
        for res in results:
            files += _write_tables(res, tmp)
        figs = plot_scene(moduli, tmp) + plot_scene(creep, tmp)
        from .figures import plot_hysteresis
        figs.append(plot_hysteresis(smap, tmp / "fig3_hysteresis.png"))
        figs += plot_scene(smap, tmp)
        files += [p.name for p in figs]
        numbers = {r.name if r.name != "strainmap" else "hysteresis_strainmap": r.numbers
                   for r in results}
        (tmp / "report.md").write_text(_report(params, moduli, creep, smap))
        files.append("report.md")
        summary = {"scene": "paper", "outdir": str(outdir), "files": files + ["summary.json"],
                   "numbers": numbers, "notes": [n for r in results for n in r.notes]}
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, default=_jsonable))
    return summary


def _fmt(x) -> str:
    return f"{x:.4g}" if isinstance(x, float) else str(x)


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
        f"- force per top node {c['force_per_node']:.6g} for 0 <= t < 40 s, then 0 to 80 s "
        f"({c['strain']} strain)",
        f"- instantaneous deformation {c['instantaneous_deformation']:.4g} (the paper: about "
        f"6e-4); before unloading {c['deformation_before_unload']:.4g}; just after "
        f"{c['deformation_after_unload']:.4g}; at 80 s {c['final_deformation']:.4g}",
    ]
    if "max_rel_err_vs_exact" in c:
        lines.append(f"- max relative error against the exact creep response "
                     f"u = F c K~ [J(t) - J(t - 40) H(t - 40)]: **{c['max_rel_err_vs_exact']:.2e}**")
    lines += [
        "",
        "Data: `creep.csv`.",
        "",
        "## Figure 3 (left): hysteresis",
        "",
        "![hysteresis](fig3_hysteresis.png)",
        "",
        f"- triangle force, slope +-1/(2 pi), period {h['period_s']:g} s, peak "
        f"{h['peak_force_per_node']:.4g} per node, {h['cycles']} cycles, {h['strain']} strain",
        "",
        "| cycle | energy per cycle | loop area | relative difference |",
        "|---|---|---|---|",
    ]
    for k, (e, a) in enumerate(zip(h["energy_per_cycle"], h["loop_area"]), start=1):
        lines.append(f"| {k} | {e:.6g} | {a:.6g} | {abs(a / e - 1):.2e} |")
    lines += [
        "",
        "Data: `hysteresis.csv`, `hysteresis_cycles.csv`.",
        "",
        "## Figure 3 (right): strain map",
        "",
        "![strain map](fig3_strainmap.png)",
        "",
        f"- link strain at t = {h['t_s']:g} s (force {h['force_per_node']:.4g} per node): "
        f"{h['strain_min']:.3g} ... {h['strain_max']:.3g}",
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
    except (ValueError, SolverError, OSError) as exc:
        msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        if not msg.startswith("kelvinnet"):
            msg = f"kelvinnet: error: {msg}"
        print(msg, file=sys.stderr)
        return _EXIT_USAGE
    _print_summary(args, summary)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
