"""Figures of the paper's scenes (matplotlib, Agg backend: no display needed)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402
from matplotlib.ticker import MaxNLocator  # noqa: E402

from .scenes import SceneResult  # noqa: E402

__all__ = ["plot_scene", "plot_moduli", "plot_creep", "plot_hysteresis", "plot_strainmap",
           "plot_custom"]

_DPI = 130


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=_DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def plot_moduli(res: SceneResult, path: Path) -> Path:
    """E', E'' against frequency: log axis over the whole sweep, and the paper's 0-6 Hz."""
    spec = res.data["spectrum"]
    _, dev = res.tables["moduli_device"]
    _, lat = res.tables["moduli_lattice"]
    w = dev[:, 0]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    wl = np.logspace(np.log10(w.min()) - 0.3, np.log10(w.max()) + 0.3, 400)
    ax1.semilogx(wl, spec.storage(wl), "C0-", label="E' exact")
    ax1.semilogx(wl, spec.loss(wl), "C1--", dashes=(8, 4), label="E'' exact")
    ax1.semilogx(w, dev[:, 4], "C0o", mfc="none", label="E' device run")
    ax1.semilogx(w, dev[:, 5], "C1s", mfc="none", label="E'' device run")
    ax1.semilogx(lat[:, 0], lat[:, 6], "k+", ms=9, label="lattice run x c (E')")
    ax1.semilogx(lat[:, 0], lat[:, 7], "kx", ms=7, label="lattice run x c (E'')")
    for tau in spec.taus:
        ax1.axvline(1 / tau, color="0.85", lw=0.8, zorder=0)
    ax1.set_xlabel(r"angular frequency $\omega$ (rad/s)")
    ax1.set_ylabel(r"modulus (units of $\tilde K$)")
    ax1.set_title("storage and loss moduli (grey: $1/\\tau_n$)")
    ax1.legend(fontsize=8, loc="upper left")
    fh = np.linspace(0.0, 6.0, 400)
    ax2.plot(fh, spec.storage(2 * np.pi * fh), "C0-", label="E' exact")
    ax2.plot(fh, spec.loss(2 * np.pi * fh), "C1--", dashes=(8, 4), label="E'' exact")
    sel = dev[:, 1] <= 6.0
    ax2.plot(dev[sel, 1], dev[sel, 4], "C0o", mfc="none", label="E' device run")
    ax2.plot(dev[sel, 1], dev[sel, 5], "C1s", mfc="none", label="E'' device run")
    ax2.set_xlim(0, 6)
    ax2.set_xlabel("frequency f (Hz)")
    ax2.set_ylabel(r"modulus (units of $\tilde K$)")
    ax2.set_title("the paper's range, 0-6 Hz")
    ax2.legend(fontsize=8, loc="center right")
    return _save(fig, path)


def plot_creep(res: SceneResult, path: Path) -> Path:
    names, tab = res.tables["creep"]
    t, u = tab[:, 0], tab[:, 2]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    if "exact" in names:
        ax.plot(t, tab[:, 3], "k-", lw=0.8, label="exact (creep compliance)")
    ax.plot(t, u, "C3o", ms=3, mfc="none", markevery=max(1, t.size // 80), label="IDA")
    ax.axvspan(res.data["t_on"], res.data["t_off"], color="C0", alpha=0.07, label="force on")
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("mean top-row displacement (length units)")
    ax.set_title(f"creep and recovery, {res.numbers['lattice']} lattice, "
                 f"{res.numbers['strain']} strain")
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_hysteresis(res: SceneResult, path: Path) -> Path:
    _, tab = res.tables["hysteresis"]
    t, F, u = tab[:, 0], tab[:, 1], tab[:, 2]
    period = res.numbers["period_s"]
    cycles = res.numbers["cycles"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11, 4.2))
    colors = plt.cm.viridis(np.linspace(0, 0.85, cycles))
    # The loop is thin against its elastic trend: the right panel removes the secant.
    slope = np.polyfit(F, u, 1)[0]
    for k in range(cycles):
        m = (t >= k * period - 1e-12) & (t <= (k + 1) * period + 1e-12)
        ax1.plot(u[m], F[m], color=colors[k], lw=1.2, label=f"cycle {k + 1}")
        ax2.plot(u[m] - slope * F[m], F[m], color=colors[k], lw=1.2, label=f"cycle {k + 1}")
    ax1.set_xlabel("mean top-row displacement u (length units)")
    ax1.set_ylabel(r"force per top node F (units of $\tilde K$ x length)")
    ax1.set_title(f"hysteresis, {res.numbers['lattice']} lattice, {res.numbers['strain']} strain, "
                  f"slope $\\pm 1/(2\\pi)$")
    ax1.legend(fontsize=8)
    ax2.set_xlabel(f"u - {slope:.4g} F (length units): loop opening")
    ax2.set_ylabel(r"force per top node F (units of $\tilde K$ x length)")
    E = res.numbers["energy_per_cycle"]
    ax2.set_title("energy per cycle: " + ", ".join(f"{e:.4g}" for e in E))
    ax2.xaxis.set_major_locator(MaxNLocator(5))
    return _save(fig, path)


def plot_strainmap(res: SceneResult, path: Path) -> Path:
    X, U = res.data["positions"], res.data["displacement"]
    links, e = res.data["links"], res.data["strain"]
    x = X + U
    segs = np.stack([x[links[:, 0]], x[links[:, 1]]], axis=1)
    fig, ax = plt.subplots(figsize=(6.2, 6.0))
    lim = float(np.max(np.abs(e))) or 1.0
    lc = LineCollection(segs, cmap="coolwarm", linewidths=2.2)
    lc.set_array(e)
    lc.set_clim(-lim, lim)
    ax.add_collection(lc)
    ax.scatter(x[:, 0], x[:, 1], s=4, c="k", zorder=3)
    ax.autoscale()
    ax.set_aspect("equal")
    ax.set_xlabel("x (length units, deformed)")
    ax.set_ylabel("y (length units, deformed)")
    ax.set_title(f"link strain ({res.numbers['strain']}), {res.numbers['lattice']}, "
                 f"t = {res.data['t']:g} s")
    fig.colorbar(lc, ax=ax, shrink=0.8, label="link strain e (dimensionless)")
    return _save(fig, path)


def plot_custom(res: SceneResult, path: Path) -> Path:
    names, tab = res.tables["response"]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    ax.plot(tab[:, 0], tab[:, 2], "C3-")
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("mean loaded-node displacement (length units)" if names[2].startswith("mean")
                  else r"total reaction force (units of $\tilde K$ x length)")
    ax2 = ax.twinx()
    ax2.plot(tab[:, 0], tab[:, 1], "0.6", lw=0.8)
    ax2.set_ylabel("load (grey)")
    ax.set_title(res.numbers["scene"], fontsize=8)
    return _save(fig, path)


_PLOTS = {"moduli": [("fig2_moduli", plot_moduli)], "creep": [("fig2_creep", plot_creep)],
          "hysteresis": [("fig3_hysteresis", plot_hysteresis)],
          "strainmap": [("fig3_strainmap", plot_strainmap)], "custom": [("response", plot_custom)]}


def plot_scene(res: SceneResult, outdir: Path) -> list[Path]:
    """Draw every figure of ``res`` into ``outdir``; returns the PNG paths."""
    return [fn(res, Path(outdir) / f"{name}.png") for name, fn in _PLOTS[res.name]]
