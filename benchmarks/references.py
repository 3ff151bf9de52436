"""Exact references of the benchmark scenes that have one, computed without any solver.

The work-precision harness measures every method against a reference that no measured
method produced (see :func:`benchmarks.harness.reference_for`).  For the linear-strain
scenes the reference is exact: with one spectrum on every link, the network's
creep-recovery is the device's (the Prony creep compliance, a closed form) scaled by the
network's static compliance, which :func:`elastic_lattice` assembles here from the
geometry alone, without :mod:`kelvinnet.assembly`.  The test suite checks these against
its own, separately written references (``tests/references.py``).
"""

from __future__ import annotations

import numpy as np

__all__ = ["elastic_lattice", "creep_recovery", "error_of"]


def elastic_lattice(net, modulus: float) -> tuple[float, float]:
    """Instantaneous linear-strain elastic response of a network (a ``kn.Network``).

    Each link adds ``K~ D D^T / L^4`` (from ``W = K~ e^2/2``, ``e = D.(u_b - u_a)/L^2``);
    the loaded nodes carry a unit force each along the load direction.

    Returns
    -------
    response : float
        Mean displacement of the loaded nodes along the direction, per unit load.
    max_strain : float
        Largest ``|link strain|`` per unit load.
    """
    import scipy.sparse as sps
    import scipy.sparse.linalg as spla
    X, links, dim = net.positions, net.links, net.dim
    n = net.n_nodes * dim
    rows, cols, vals = [], [], []
    for a, b in links:
        D = X[b] - X[a]
        k = modulus * np.outer(D, D) / (D @ D) ** 2
        for p, sp_ in ((a, -1), (b, 1)):
            for q, sq in ((a, -1), (b, 1)):
                for i in range(dim):
                    for j in range(dim):
                        rows.append(p * dim + i)
                        cols.append(q * dim + j)
                        vals.append(sp_ * sq * k[i, j])
    K = sps.csc_matrix((vals, (rows, cols)), shape=(n, n))
    free = np.flatnonzero(~net.fixed.reshape(-1))
    f = np.zeros(n)
    for c in range(dim):
        f[net.loaded * dim + c] = net.direction[c]
    u = np.zeros(n)
    u[free] = spla.spsolve(K[free][:, free].tocsc(), f[free])
    U = u.reshape(-1, dim)
    response = float(np.mean(U[net.loaded] @ net.direction))
    D = X[links[:, 1]] - X[links[:, 0]]
    e = np.einsum("ij,ij->i", D, U[links[:, 1]] - U[links[:, 0]]) / np.einsum("ij,ij->i", D, D)
    return response, float(np.max(np.abs(e)))


def creep_recovery(spec, amplitude: float, static: float, t_off: float,
                   t: np.ndarray) -> np.ndarray:
    """Force ``amplitude`` per loaded node on ``[0, t_off)``, linear strain, ``spec`` on every
    link: ``amplitude * static * K~ [J(t) - H(t - t_off) J(t - t_off)]``.

    ``static`` is the static response per unit load at link modulus ``K~`` (1/K~ for the
    device); ``J`` is ``spec.creep_compliance``, the closed form of the Prony spectrum.
    """
    J = spec.creep_compliance
    t = np.asarray(t, dtype=float)
    off = np.where(t >= t_off, J(np.maximum(t - t_off, 0.0)), 0.0)
    return amplitude * static * spec.modulus * (J(t) - off)


def error_of(response: np.ndarray, ref: np.ndarray) -> float:
    """The error metric (DESIGN.md): ``max_t |response - ref| / max_t |ref|``."""
    return float(np.max(np.abs(np.asarray(response) - ref)) / np.max(np.abs(ref)))
