"""Figures: plots of any :class:`~kelvinnet.Solution`, and the paper's figures.

Needs matplotlib (the ``plot`` extra: ``pip install 'kelvinnet[plot]'``); importing this
module without it raises ``ImportError`` with that hint.  The Agg backend is used, so no
display is needed.

Units: the model is dimensionless in length and stiffness.  Lengths are in units of the
lattice spacing (the rest length of an axis link), forces and moduli in units of the
link modulus ``K~`` (a link's force per unit strain), strain is dimensionless and time
is in seconds.

Solution plots (each returns the ``Axes`` it drew on):

- :func:`plot_response`: response and load against time;
- :func:`plot_strain_map`: link strain (or stress) over the deformed network at any output time;
- :func:`plot_loop`: response against load, one colour per cycle (cyclic loads).
"""

from __future__ import annotations

from pathlib import Path

try:
    import matplotlib
except ImportError as exc:  # pragma: no cover - exercised by a subprocess test
    raise ImportError(f"kelvinnet figures need matplotlib, which is not installed "
                      f"({exc}): pip install 'kelvinnet[plot]'") from None

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import LineCollection  # noqa: E402

from ..solution import Solution  # noqa: E402
from .scenes import SceneResult  # noqa: E402

__all__ = ["plot_response", "plot_strain_map", "plot_loop", "plot_moduli", "plot_creep",
           "plot_hysteresis", "plot_strainmap", "plot_custom", "SCENE_FIGURES",
           "LENGTH", "FORCE"]

_DPI = 130
#: Axis-label units.
LENGTH = "lattice spacings"
FORCE = r"units of $\tilde K$"


def _save(fig, path: Path) -> Path:
    fig.savefig(path, dpi=_DPI, bbox_inches="tight")
    plt.close(fig)
    return Path(path)


def _axes(ax, figsize=(6.5, 4.2)):
    if ax is None:
        _, ax = plt.subplots(figsize=figsize)
    return ax


def _check_solution(sol) -> None:
    if not isinstance(sol, Solution):
        raise ValueError(f"sol must be a kelvinnet Solution, got {type(sol).__name__}")


def _response_label(control: str) -> str:
    if control == "force":
        return f"mean loaded-node displacement u ({LENGTH})"
    if control == "displacement":
        return f"total reaction force R ({FORCE})"
    raise ValueError(f"control must be 'force' or 'displacement', got {control!r}")


def _load_label(control: str) -> str:
    return (f"force per loaded node F ({FORCE})" if control == "force"
            else f"prescribed displacement ({LENGTH})")


# -- plots of a Solution -----------------------------------------------------------
def plot_response(sol: Solution, control: str = "force", ax=None, show_load: bool = True,
                  from_time: float | None = None):
    """Response and (on a second axis, grey) load against time.

    Parameters
    ----------
    sol : Solution
    control : {"force", "displacement"}
        The scene's control (it sets what the response is, and the axis labels).
    ax : matplotlib Axes, optional
    show_load : bool
        Draw the load on a right-hand axis.
    from_time : float, optional
        Start the time axis here (``< 0``: draw the state at rest before the load, so
        a jump at ``t = 0`` shows as a jump from zero).

    Returns
    -------
    matplotlib Axes
    """
    _check_solution(sol)
    label = _response_label(control)
    ax = _axes(ax)
    t, y, f = sol.t, sol.response, sol.load
    if np.ndim(f) == 2:  # load groups: the first group's load, as the response is
        f = f[:, 0]
    if from_time is not None:
        if not from_time < t[0]:
            raise ValueError(f"from_time must precede the first output {t[0]:g}, "
                             f"got {from_time!r}")
        # Every load is 0 before t = 0 and the network is at rest: response 0.
        t, y, f = np.r_[from_time, t[0], t], np.r_[0.0, 0.0, y], np.r_[0.0, 0.0, f]
    ax.plot(t, y, "C3-", lw=1.4, label="response")
    ax.set_xlabel("time t (s)")
    ax.set_ylabel(label)
    if show_load:
        ax2 = ax.twinx()
        ax2.plot(t, f, color="0.55", lw=0.9)
        ax2.set_ylabel(_load_label(control) + ", grey", color="0.4")
    return ax


def _output_index(sol: Solution, time: float | None) -> int:
    if time is None:
        return sol.t.size - 1
    if not (sol.t[0] - 1e-12 * max(1.0, abs(sol.t[-1])) <= time
            <= sol.t[-1] * (1 + 1e-12) + 1e-300):
        raise ValueError(f"time must lie in the output range [{sol.t[0]:g}, {sol.t[-1]:g}], "
                         f"got {time!r}")
    return int(np.argmin(np.abs(sol.t - time)))


def plot_strain_map(sol: Solution, network, time: float | None = None, ax=None,
                    field: str = "strain", deformed: bool = True):
    """Link strain (or stress) over a 2-D network at the output time nearest ``time``.

    The colour scale is sequential (viridis) over the data's own range at that time;
    links are drawn as lines on top of small node markers.

    Parameters
    ----------
    sol : Solution
    network : Network
        The solved scene's network (its positions and links).
    time : float, optional
        An output time (the nearest output is drawn; default the last).
    ax : matplotlib Axes, optional
    field : {"strain", "stress"}
    deformed : bool
        Draw the links at their deformed positions (true scale).

    Returns
    -------
    matplotlib Axes
    """
    _check_solution(sol)
    if field not in ("strain", "stress"):
        raise ValueError(f"field must be 'strain' or 'stress', got {field!r}")
    X = np.asarray(network.positions, dtype=float)
    links = np.asarray(network.links)
    if X.ndim != 2 or X.shape[1] != 2:
        raise ValueError(f"a strain map needs a 2-D network, got positions of shape {X.shape}")
    if sol.displacement.shape[1:] != X.shape or sol.strain.shape[1] != links.shape[0]:
        raise ValueError("network does not match the solution (node or link count differs)")
    k = _output_index(sol, time)
    x = X + sol.displacement[k] if deformed else X
    values = (sol.strain if field == "strain" else sol.stress)[k]
    ax = _axes(ax, figsize=(6.2, 6.0))
    segs = np.stack([x[links[:, 0]], x[links[:, 1]]], axis=1)
    lo, hi = float(values.min()), float(values.max())
    if hi == lo:  # a uniform field: a range around it so the colour bar exists
        lo, hi = lo - 0.5 * (abs(lo) or 1.0), hi + 0.5 * (abs(hi) or 1.0)
    ax.scatter(x[:, 0], x[:, 1], s=2, c="0.35", zorder=1, linewidths=0)
    lc = LineCollection(segs, cmap="viridis", linewidths=2.0, zorder=2)
    lc.set_array(values)
    lc.set_clim(lo, hi)
    ax.add_collection(lc)
    ax.autoscale()
    ax.set_aspect("equal")
    where = "deformed" if deformed else "reference"
    ax.set_xlabel(f"x ({LENGTH}, {where} positions)")
    ax.set_ylabel(f"y ({LENGTH}, {where} positions)")
    ax.set_title(f"link {field} at t = {sol.t[k]:.4g} s")
    unit = "dimensionless" if field == "strain" else FORCE
    ax.figure.colorbar(lc, ax=ax, shrink=0.8,
                       label=f"link {field} ({unit}); range {values.min():.3g} ... "
                             f"{values.max():.3g}")
    return ax


def plot_loop(sol: Solution, period: float | None = None, control: str = "force", ax=None):
    """Response against load (a hysteresis loop), one colour per cycle of ``period``.

    Returns
    -------
    matplotlib Axes
    """
    _check_solution(sol)
    ax = _axes(ax, figsize=(5.5, 4.4))
    t, y, f = sol.t, sol.response, sol.load
    if np.ndim(f) == 2:  # load groups: the first group's load, as the response is
        f = f[:, 0]
    if period is None:
        ax.plot(y, f, "C0-", lw=1.2)
    else:
        if not period > 0:
            raise ValueError(f"period must be positive, got {period!r}")
        n = max(1, int(np.ceil(t[-1] / period * (1 - 1e-12))))
        colors = plt.cm.viridis(np.linspace(0, 0.85, n))
        for c in range(n):
            m = (t >= c * period - 1e-9 * period) & (t <= (c + 1) * period + 1e-9 * period)
            ax.plot(y[m], f[m], color=colors[c], lw=1.3, label=f"cycle {c + 1}")
        ax.legend(fontsize=8)
    ax.set_xlabel(_response_label(control))
    ax.set_ylabel(_load_label(control))
    return ax


# -- the paper's figures (from a scene run) --------------------------------------------
def plot_moduli(res: SceneResult, path: Path) -> Path:
    """E', E'' against angular frequency on a log axis, and the runs' relative errors."""
    spec = res.data["spectrum"]
    _, dev = res.tables["moduli_device"]
    _, lat = res.tables["moduli_lattice"]
    w = dev[:, 0]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.4))
    lo = min(w.min(), 1.0 / spec.taus.max()) if spec.taus.size else w.min()
    wl = np.logspace(np.log10(lo) - 0.5, np.log10(w.max()) + 0.5, 500)
    band = (2 * np.pi * 0.5, 2 * np.pi * 6.0)
    for ax in (ax1, ax2):
        ax.axvspan(*band, color="C2", alpha=0.08, lw=0)
        for tau in spec.taus:
            ax.axvline(1 / tau, color="0.85", lw=0.8, zorder=0)
    ax1.semilogx(wl, spec.storage(wl), "C0-", label="E' exact")
    ax1.semilogx(wl, spec.loss(wl), "C1--", label="E'' exact")
    ax1.semilogx(w, dev[:, 4], "C0o", mfc="none", label="E' device, time-domain run")
    ax1.semilogx(w, dev[:, 5], "C1s", mfc="none", label="E'' device, time-domain run")
    ax1.semilogx(lat[:, 0], lat[:, 6], "k+", ms=10, label="E' lattice run x static compliance")
    ax1.semilogx(lat[:, 0], lat[:, 7], "kx", ms=7, label="E'' lattice run x static compliance")
    ax1.set_xlabel(r"angular frequency $\omega$ (rad/s, log scale)")
    ax1.set_ylabel(f"storage E', loss E'' modulus ({FORCE})")
    ax1.set_title("moduli (grey lines: $1/\\tau_n$; green band: the paper's 0.5-6 Hz)",
                  fontsize=10)
    ax1.set_ylim(bottom=0)
    ax1.legend(fontsize=7.5, loc="center left")
    ax2.loglog(w, np.maximum(dev[:, 6], 1e-17), "C0o", mfc="none", label="E' device")
    ax2.loglog(w, np.maximum(dev[:, 7], 1e-17), "C1s", mfc="none", label="E'' device")
    ax2.set_xlabel(r"angular frequency $\omega$ (rad/s, log scale)")
    ax2.set_ylabel("relative error |run / exact - 1| (dimensionless)")
    ax2.set_title("error of the time-domain moduli against the exact formulas", fontsize=10)
    ax2.legend(fontsize=8)
    return _save(fig, path)


def plot_creep(res: SceneResult, path: Path) -> Path:
    """The response against time, from before the load so the jump from zero shows."""
    names, tab = res.tables["creep"]
    t, F, u = tab[:, 0], tab[:, 1], tab[:, 2]
    force = res.numbers.get("control", "force") == "force"
    lead = 0.05 * (t[-1] - t[0])
    pre = np.array([t[0] - lead, t[0]])
    fig, ax = plt.subplots(figsize=(7.0, 4.4))
    ax.axvspan(res.data["t_on"], res.data["t_off"], color="C0", alpha=0.07,
               label="load on")
    if "exact" in names:
        # The exact curve with its jumps: at rest before t_on, then the tabulated values.
        formula = (r"$u = F c \tilde K [J(t) - J(t-40) H(t-40)]$" if force
                   else r"$R = u k [g(t) - g(t-40) H(t-40)]$")
        ax.plot(np.r_[pre, t], np.r_[0.0, 0.0, tab[:, 3]], "k-", lw=0.9,
                label=f"exact: {formula}")
    ax.plot(pre, [0.0, 0.0], "C3-", lw=1.0)
    ax.plot(t, u, "C3o", ms=3, mfc="none", markevery=max(1, t.size // 80),
            label=f"kelvinnet ({res.numbers.get('method', 'ida')})")
    ax.set_xlim(pre[0], t[-1])
    ax.set_xlabel("time t (s)")
    if force:
        ax.set_ylabel(f"mean top-row displacement u ({LENGTH})")
        title = f"creep and recovery, force {F.max():.4g} per top node"
    else:
        ax.set_ylabel(f"total reaction on the top row R ({FORCE})")
        title = f"relaxation and recovery, top row held at {F.max():.4g}"
    ax.set_title(f"{title}, {res.numbers['lattice']} lattice, {res.numbers['strain']} strain",
                 fontsize=10)
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 3))
    ax.legend(fontsize=8, loc="center right")
    return _save(fig, path)


def plot_hysteresis(res: SceneResult, path: Path) -> Path:
    """Load and deformation against time, and the loop of every cycle."""
    _, tab = res.tables["hysteresis"]
    t, F, u = tab[:, 0], tab[:, 1], tab[:, 2]
    h = res.numbers
    period, cycles = h["period_s"], h["cycles"]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12.5, 4.6), layout="constrained")
    fig.get_layout_engine().set(wspace=0.08)
    ax1.plot(t, u, "C3-", lw=1.4)
    ax1.set_xlabel("time t (s)")
    ax1.set_ylabel(f"mean top-row displacement u ({LENGTH})", color="C3")
    ax1b = ax1.twinx()
    ax1b.plot(t, F, color="0.5", lw=0.9)
    ax1b.set_ylabel(f"force per top node F ({FORCE}), grey", color="0.4")
    ax1.set_title(f"deformation history, {h['lattice']} lattice, {h['strain']} strain",
                  fontsize=10)
    colors = plt.cm.viridis(np.linspace(0, 0.85, cycles))
    for k in range(cycles):
        m = (t >= k * period - 1e-9 * period) & (t <= (k + 1) * period + 1e-9 * period)
        ax2.plot(u[m], F[m], color=colors[k], lw=1.4,
                 label=f"cycle {k + 1}: loop area x n_top = {h['loop_area'][k]:.4g}")
    ax2.set_xlabel(f"mean top-row displacement u ({LENGTH})")
    ax2.set_ylabel(f"force per top node F ({FORCE})")
    ax2.set_title(f"loops: tension-only triangle, slope $1/(2\\pi)$, period {period:g} s; "
                  f"tan $\\delta$(2$\\pi$/period) = {h['tan_delta_at_2pi_over_period']:.3f}",
                  fontsize=10)
    ax2.legend(fontsize=8, loc="upper left")
    return _save(fig, path)


def plot_strainmap(res: SceneResult, path: Path) -> Path:
    """The lattice's link strain at the run's last peak (see :func:`plot_strain_map`)."""
    sol, net = res.data["solution"], res.data["network"]
    fig, ax = plt.subplots(figsize=(6.6, 6.2))
    plot_strain_map(sol, net, time=res.data["t"], ax=ax)
    ax.set_title(f"link strain ({res.numbers['strain']}), {res.numbers['lattice']} lattice, "
                 f"t = {res.data['t']:.4g} s (force {res.numbers['force_per_node']:.3g} "
                 "per top node)", fontsize=10)
    return _save(fig, path)


def plot_custom(res: SceneResult, path: Path) -> Path:
    fig, ax = plt.subplots(figsize=(7.0, 4.4))
    plot_response(res.data["solution"], control=res.data["control"], ax=ax)
    ax.set_title(res.numbers["scene"], fontsize=8)
    return _save(fig, path)


#: The figures of each scene: ``(file stem, function(result, path))``.
SCENE_FIGURES = {
    "moduli": [("fig2_moduli", plot_moduli)], "creep": [("fig2_creep", plot_creep)],
    "hysteresis": [("fig3_hysteresis", plot_hysteresis)],
    "strainmap": [("fig3_hysteresis", plot_hysteresis), ("fig3_strainmap", plot_strainmap)],
    "custom": [("response", plot_custom)],
}


def plot_scene(res: SceneResult, outdir: Path) -> list[Path]:
    """Draw every figure of ``res`` into ``outdir``; returns the PNG paths."""
    return [fn(res, Path(outdir) / f"{name}.png") for name, fn in SCENE_FIGURES[res.name]]
