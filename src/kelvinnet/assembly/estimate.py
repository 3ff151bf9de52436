"""What a solve will need in memory, estimated from the scene alone, before any work.

A solve holds four kinds of arrays: the assembly's index maps (a few per link), the
integrator's vectors (IDA's history array and work vectors, GMRES's Krylov basis: a few
dozen copies of the state), the factorization of the displacement system (or of the
whole Jacobian on the ``"sparse"`` path), and the outputs (what is kept per output time,
then the fields: displacement, strain and stress at every output).  None of this needs
the assembly to be built: the counts come from the network, and the factorization's
fill from the two orderings the package uses (:mod:`kelvinnet.assembly.factor`): the
band of the node numbering, or SuperLU's minimum-degree fill, which on the paper's
lattices grows as ``nnz(K) * 0.9 n^0.22``, a formula above every measured fill
(docs/developer.md has the measurements).

:func:`check_memory` compares the estimate with the memory the machine has available
(``MemAvailable`` in ``/proc/meminfo``, read at each call) and refuses a solve that does
not fit with :class:`kelvinnet.errors.InsufficientMemory`, naming both.  The estimate
aims to be an upper bound within a factor of about two; it is a guard against runs that
cannot fit (the 1000 x 1000 lattice asks for tens of GiB), not a tight prediction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InsufficientMemory
from ..model.keep import Kept
from ..model.scene import Scene

__all__ = ["MemoryEstimate", "estimate_solve", "available_memory", "check_memory",
           "check_bytes", "lattice_lower_bound", "GIB"]

GIB = float(1 << 30)
#: bytes per entry of a sparse factor (value and row index) and of a CSC matrix
_SPARSE_ENTRY = 12
#: state-sized vectors IDA holds: 6 history columns, about 10 work vectors, and for the
#: Krylov paths a basis of 10 + 2 (with the compiled callbacks' own buffers); the
#: embedded driver of affine links has no Krylov basis (measured on lattice(500, 500):
#: 18 vectors' worth while integrating, and the restarts' temporaries)
_IDA_VECTORS = {"sparse": 20, "schur": 40, "embedded": 40, "embedded-affine": 24}
#: bytes per link of the assembly's index maps, scatters and kernel temporaries
_PER_LINK = 400
_PER_NODE = 120
_MARGIN = 0.25
#: numbers of streamed fields held in memory at once (about a chunk of
#: :mod:`kelvinnet.assembly.outputs`)
_STREAM_CHUNK = (64 << 20) // 8


@dataclass(frozen=True)
class MemoryEstimate:
    """Estimated peak bytes of one solve, by part (``parts``: name -> bytes)."""

    parts: dict

    @property
    def total(self) -> int:
        return int(sum(self.parts.values()))

    def describe(self) -> str:
        shown = sorted(self.parts.items(), key=lambda kv: -kv[1])
        return ", ".join(f"{name} {nbytes / GIB:.3g} GiB" for name, nbytes in shown)


def _counts(scene: Scene) -> dict:
    net = scene.net
    dim, n_nodes, n_links = net.dim, net.n_nodes, net.n_links
    constrained = int(scene.held_dofs().sum())  # clamped and prescribed
    n_free = n_nodes * dim - constrained
    n_q = scene.n_q
    # K_xx: one dim x dim block per node and two per link (upper bound: fixed dofs drop)
    nnz_k = dim * dim * (n_nodes + 2 * n_links)
    span = int(np.max(np.abs(net.links[:, 1] - net.links[:, 0])))
    kd = dim * span + dim - 1  # half-bandwidth of the node numbering
    n_v = max(n_free, 0) if scene.mass is not None else 0  # velocities: at most one per dof
    return {"dim": dim, "n_nodes": n_nodes, "n_links": n_links, "n_free": max(n_free, 0),
            "n_q": n_q, "n_y": max(n_free, 0) + n_q + n_v, "nnz_k": nnz_k, "kd": kd,
            "n_v": n_v}


def _factor_entries(c: dict) -> float:
    """Entries of one factorization of the displacement system: the band of the node
    numbering or SuperLU's fill, whichever is smaller (the factorizer picks the band
    only when it is not much larger than the matrix)."""
    n = c["n_free"]
    if n == 0:
        return 0.0
    band = n * (c["kd"] + 1.0)
    superlu = c["nnz_k"] * max(1.0, 0.9 * n**0.22)
    return min(band, superlu)


def _constant_factor_bytes(c: dict) -> tuple[float, float]:
    """Bytes of the one factorization without pivoting of an affine scene's constant
    tangent, and of what its set-up holds besides for a while: the band (8 bytes an
    entry) or the sparse Cholesky, whichever is smaller, counted at 16 bytes an entry of
    ``L`` (the supernodal one stores 8 and an index per supernode row: this is an upper
    bound) with a set-up term of one SuperLU factorization (the minimum-degree ordering
    of a network without positions; with positions, nested dissection needs none, so
    again an upper bound).  ``L``'s fill on lattices, measured in minimum-degree order,
    grew as ``nnz(K) * 0.36 ... 0.44 n^0.22`` (100 x 100 ... 500 x 500), here
    ``0.45 n^0.22``."""
    n = c["n_free"]
    if n == 0:
        return 0.0, 0.0
    band = 8.0 * n * (c["kd"] + 2.0)
    fill = c["nnz_k"] * max(1.0, 0.45 * n**0.22)
    sparse = 16.0 * fill + 8.0 * (5 * n + c["nnz_k"])
    if band <= sparse:
        return band, 0.0
    return sparse, _SPARSE_ENTRY * _factor_entries(c)


def _kept_sizes(scene: Scene, n_t: int, kept: Kept | None) -> tuple[float, float, float]:
    """Numbers stored per solve for what ``kept`` keeps: the response part (every
    output), the field part (free displacements and arm sums at the kept outputs; with
    mass the velocities of the kept nodes there) and the fields themselves, the
    reactions and per-group responses included (:mod:`kelvinnet.assembly.outputs`;
    upper bounds: every dof of a node counted free)."""
    net = scene.net
    dim, n_nodes, n_links = net.dim, net.n_nodes, net.n_links
    mass = dim * (scene.mass is not None)  # velocities per node
    held = scene.held_dofs()
    n_held = int(held.sum())
    # reactions and per-group responses, with load groups, mass or damping (every output)
    reported = n_t * (n_held + len(scene.groups or ())) if (
        scene.groups is not None or scene.dynamic) else 0
    if kept is None or kept.full:
        return (0.0, n_t * (n_nodes * (dim + mass) + n_links),
                n_t * (n_nodes * (dim + mass) + 2 * n_links) + reported)
    links = net.links
    loaded = np.asarray(net.loaded)
    if scene.control == "force":
        nodes, at = loaded, np.zeros(links.shape[0], dtype=bool)
    else:
        at = np.isin(links, loaded).any(axis=1)
        nodes = np.union1d(links[at, 0], links[at, 1])
    if reported:  # the links at a held dof, their ends and the force groups' nodes
        at |= held[links].any(axis=(1, 2))
        extra = [links[at].reshape(-1)]
        extra += [g.nodes for g in scene.groups or () if g.control == "force"]
        nodes = np.union1d(nodes, np.concatenate(extra))
    response = n_t * (int(at.sum()) + nodes.size * dim)
    ends = np.union1d(kept.nodes, links[kept.links].reshape(-1)).size
    n_f = kept.times.size
    stored = n_f * (ends * dim + kept.links.size + kept.nodes.size * mass)
    fields = n_f * (kept.nodes.size * (dim + mass) + 2 * kept.links.size) + reported
    return float(response), float(stored), float(fields)


def estimate_solve(scene: Scene, n_t: int, method: str = "ida",
                   linsolver: str = "auto", kept: Kept | None = None) -> MemoryEstimate:
    """Peak memory of ``solve(scene, method, t_eval of n_t times, keep=kept)``, by part.

    ``kept`` (default every field): the outputs count only what it keeps; fields
    streamed to files (``kept.path``) count one chunk of them, not the whole.

    ``linsolver`` (IDA only): ``"auto"`` is estimated as the larger of its two paths
    for large systems (``"schur"``, ``"embedded"``).
    Volterra's history (``O(steps x links)``) depends on its grid and is added by
    :func:`kelvinnet.solvers.volterra.solve_volterra` itself (:func:`check_bytes`).
    """
    c = _counts(scene)
    nf, nl, ny = c["n_free"], c["n_links"], c["n_y"]
    n_t = int(n_t)
    parts = {"assembly": _PER_LINK * nl + _PER_NODE * c["n_nodes"]}
    response, stored, fields = _kept_sizes(scene, n_t, kept)
    if kept is not None and kept.path is not None:  # streamed: held a chunk at a time
        stored, fields = min(stored, _STREAM_CHUNK), min(fields, _STREAM_CHUNK)
    # what the solve stores at the outputs to build the kept fields, and the fields of
    # the Solution (displacement, strain, stress of what is kept; the response and
    # the load at every output)
    stored_bytes = 8 * (response + stored)
    fields = 8 * (fields + 2 * n_t)
    factor = _SPARSE_ENTRY * _factor_entries(c)
    if method == "ida":
        # "auto" runs "sparse" only below 64 free displacements, where nothing is large
        paths = ("schur", "embedded") if linsolver == "auto" else (linsolver,)
        best = 0.0
        # factorizations alive at once: Newton's tangent and the solver's, and for links
        # that are not affine the Schur complement refactorized beside its predecessor
        laws = [scene.energy] if scene.uniform else [m.energy for _, m in scene.materials]
        affine = scene.strain == "linear" and all(law.name == "quadratic" for law in laws)
        factors = 2 if affine else 3
        for path in paths:
            need = 8 * _IDA_VECTORS[path] * ny + factors * factor
            if affine and path != "sparse":
                # the one factorization of the constant tangent that Newton and the
                # linear solver share, beside IDA's vectors (on the embedded driver no
                # Krylov basis: the solver is the factorization); the sparse one's
                # ordering is set-up only, before IDA's vectors exist
                held, setup = _constant_factor_bytes(c)
                vectors = _IDA_VECTORS["embedded-affine" if path == "embedded" else path]
                need = max(8 * vectors * ny, setup) + held
            if path == "sparse":
                # the whole Jacobian: pattern, scatter map and the index arrays that build
                # them (about 150 bytes per entry, docs/developer.md), and SuperLU_MT's fill
                nnz_j = c["nnz_k"] + c["n_q"] * (4 * c["dim"] + 1)
                need += 150 * nnz_j + _SPARSE_ENTRY * _factor_entries(c)
            best = max(best, need)
        parts["integrator and factorization"] = best
        parts["outputs"] = stored_bytes + fields
    else:
        parts["integrator and factorization"] = 16 * 8 * ny + 2 * factor
        # the reduced ODE with affine links holds every output's arm sums and free
        # displacements until its one solve at the end, whatever is kept
        whole = 8 * n_t * (nf + nl) if method == "reduced" else 0
        parts["outputs"] = stored_bytes + whole + fields
    # what the parts leave out (temporaries of the kernels and scatters, allocator
    # slack): the measured peaks exceeded the sum of the parts by less than _MARGIN
    # (docs/developer.md)
    parts["temporaries"] = _MARGIN * sum(parts.values())
    return MemoryEstimate({k: int(v) for k, v in parts.items()})


def available_memory() -> int | None:
    """Bytes the machine can give a new allocation now (``MemAvailable`` of
    ``/proc/meminfo``), or ``None`` where that is not known (then nothing is refused)."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def check_bytes(needed: float, what: str, remedy: str) -> None:
    """Refuse (``InsufficientMemory``) when ``needed`` bytes exceed what is available."""
    available = available_memory()
    if available is not None and needed > available:
        raise InsufficientMemory(
            f"{what} needs about {needed / GIB:.3g} GiB, more than the {available / GIB:.3g} "
            f"GiB this machine has available (MemAvailable); {remedy}", needed, available)


def check_memory(scene: Scene, n_t: int, method: str = "ida", linsolver: str = "auto",
                 kept: Kept | None = None) -> None:
    """Refuse a solve whose estimated peak memory exceeds the machine's available
    memory, before any work, naming the estimate by part."""
    est = estimate_solve(scene, n_t, method, linsolver, kept)
    what = "" if kept is None else f", keeping {kept.describe()}"
    check_bytes(est.total, f"solving {scene.net!r} with {method} at {n_t} output times"
                f"{what} ({est.describe()})",
                "use fewer output times (t_eval), keep fewer fields (keep=) or a smaller "
                "network")


def lattice_lower_bound(nx: int, ny: int) -> int:
    """Bytes that any IDA solve of ``lattice(nx, ny)`` needs at least, from its size
    alone: the network's own arrays and one factorization of its displacement system
    (no internal variables, no outputs).  Lets a caller refuse an oversized lattice
    before building it (building 25 million nodes takes tens of seconds)."""
    nx, ny = int(nx), int(ny)
    n_nodes = nx * ny
    n_links = max(0, 3 * nx * ny - 2 * nx - 2 * ny + 1)
    n_free = 2 * (n_nodes - nx)  # the bottom row is clamped
    c = {"dim": 2, "n_nodes": n_nodes, "n_links": n_links, "n_free": n_free, "n_q": 0,
         "n_y": n_free, "nnz_k": 4 * (n_nodes + 2 * n_links), "kd": 2 * (nx + 1) + 1}
    # the smaller of SuperLU's factors and the compiled L D L^T at the lowest fill
    # coefficient measured (0.36 of the 0.45 that _constant_factor_bytes takes)
    factor = min(_SPARSE_ENTRY * _factor_entries(c), 0.8 * _constant_factor_bytes(c)[0])
    return int(_PER_LINK * n_links + _PER_NODE * n_nodes + factor)
