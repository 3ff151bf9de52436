"""Scales shared by the solvers: the instantaneous linear response to the load's peak,
and the tolerance scales taken from it."""

from __future__ import annotations

import numpy as np

from ..assembly import Assembly
from .newton import tangent_lu

__all__ = ["tolerance_scales", "linear_response"]


def linear_response(asm: Assembly, value: float) -> np.ndarray:
    """Full displacement of the instantaneous linearised response to load ``value``."""
    Q = np.zeros((asm.n_links, asm.N))
    x0 = np.zeros(asm.n_free)
    R = asm.equilibrium_residual(x0, Q, value)
    x = tangent_lu(asm, x0, Q, value).solve(-R) if asm.n_free else x0
    return asm.displacements(np.concatenate([x, Q.reshape(-1)]), value)


def tolerance_scales(asm: Assembly) -> tuple[float, np.ndarray]:
    """Typical magnitudes ``(displacement, Q per arm)`` for absolute tolerances.

    Taken from the instantaneous linear response to the load's peak, so that
    ``atol = rtol * scale`` asks for the same relative accuracy whatever the units.
    """
    peak = asm.scene.load.peak
    u = linear_response(asm, peak)
    y = np.concatenate([u[asm.free_dofs], np.zeros(asm.n_links * asm.N)])
    _, Q = asm.split(y)
    (e,) = asm.kernels.strain(*asm.link_args(u, Q))
    u_scale = float(np.max(np.abs(u))) or 1.0
    e_scale = float(np.max(np.abs(e))) or 1.0
    return u_scale, asm.gammas * asm.scene.spec.modulus * e_scale
