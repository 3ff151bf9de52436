"""The figure of a Prony fit: measured data against the fitted spectrum, and the error."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..model.measured import MasterCurve  # noqa: E402
from ..model.spectrum import Prony  # noqa: E402

__all__ = ["plot_fit"]


def plot_fit(curve: MasterCurve, spec: Prony, path, tolerance: float | None = None,
             title: str | None = None) -> Path:
    """Draw ``curve`` (markers) against ``spec`` (lines), and the relative error per point.

    Parameters
    ----------
    curve : MasterCurve
        The measured data (frequency or time).
    spec : Prony
        The spectrum (fitted to ``curve``, or from elsewhere).
    path : str or Path
        Image file to write (``.png``, ``.pdf``, ``.svg``).
    tolerance : float, optional
        Drawn as a line on the error panel.
    title : str, optional

    Returns
    -------
    Path
    """
    if not isinstance(curve, MasterCurve) or not isinstance(spec, Prony):
        raise ValueError("plot_fit takes a MasterCurve and a Prony spectrum")
    path = Path(path)
    unit = f" ({curve.modulus_unit})" if curve.modulus_unit else ""
    err = curve.error_of(spec)
    fig, (ax, ax_err) = plt.subplots(1, 2, figsize=(11, 4.3))
    if curve.kind == "frequency":
        f = curve.omega / (2 * np.pi)
        fl = np.logspace(np.log10(f.min()), np.log10(f.max()), 600)
        ax.loglog(f, curve.storage, "o", color="C0", ms=3.5, mfc="none", label="E' measured")
        ax.loglog(f, curve.loss, "s", color="C1", ms=3.5, mfc="none", label="E'' measured")
        ax.loglog(fl, spec.storage(2 * np.pi * fl), "-", color="C0", lw=1.6, label="E' fit")
        ax.loglog(fl, spec.loss(2 * np.pi * fl), "--", color="C1", lw=1.6, label="E'' fit")
        ax.set_xlabel("frequency f (Hz)")
        ax.set_ylabel(f"storage E', loss E''{unit}")
        x = f
        rel_s = np.abs(spec.storage(curve.omega) - curve.storage) / curve.storage
        rel_l = np.abs(spec.loss(curve.omega) - curve.loss) / curve.loss
        ax_err.semilogx(x, rel_s, ".", color="C0", ms=3, alpha=0.5, label="|ΔE'| / E'")
        ax_err.semilogx(x, rel_l, ".", color="C1", ms=3, alpha=0.5, label="|ΔE''| / E''")
        ax_err.semilogx(x, err.relative, "k+", ms=4, label="|ΔE*| / |E*|")
        ax_err.set_xlabel("frequency f (Hz)")
    else:
        t = curve.t
        pos = t > 0
        tl = np.logspace(np.log10(t[pos].min()), np.log10(t.max()), 600)
        ax.loglog(t[pos], curve.relaxation[pos], "o", color="C0", ms=3.5, mfc="none",
                  label="G measured")
        ax.loglog(tl, spec.relaxation(tl), "-", color="C0", lw=1.6, label="G fit")
        tu = f" ({curve.time_unit})" if curve.time_unit else ""
        ax.set_xlabel(f"time t{tu}")
        ax.set_ylabel(f"relaxation modulus G{unit}")
        x = np.where(pos, t, np.nan)
        ax_err.semilogx(x, err.relative, "k+", ms=4, label="|ΔG| / G")
        ax_err.set_xlabel(f"time t{tu}")
    for tau in spec.taus:
        xv = 1 / (2 * np.pi * tau) if curve.kind == "frequency" else tau
        ax.axvline(xv, color="0.9", lw=0.6, zorder=0)
    ax.legend(fontsize=8)
    ax.set_title(title or f"Prony fit, {spec.n_arms} arms (grey: relaxation times)")
    if tolerance is not None:
        ax_err.axhline(tolerance, color="C3", lw=1, ls=":", label=f"tolerance {tolerance:g}")
    ax_err.set_yscale("log")
    ax_err.set_ylabel("relative error (1)")
    ax_err.set_title(f"error of the fit: max {err.max:.3g}, rms {err.rms:.3g}")
    ax_err.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=130, bbox_inches="tight")
    plt.close(fig)
    return path
