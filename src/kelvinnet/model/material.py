"""One link law: a Prony spectrum at a modulus ``K~``, and an elastic energy with
``W''(0) = K~``; and the resolution of a scene's materials (which link has which).

A scene given one spectrum (``Scene(net, spec, energy=...)``) is the special case of
one material on every link: it resolves to exactly that scene, so the single-material
path stays today's.  Materials equal in every physical respect (active arms, modulus,
energy) are merged, so that links sharing a law share one block of the assembly.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .checks import check_positive
from .elastic import ElasticLaw, Fung, elastic_law
from .spectrum import Prony

__all__ = ["Material", "resolve_materials"]


@dataclass(frozen=True, eq=False)
class Material:
    """The law of a link: relaxation ``G(t) = K~ [gamma0 + sum_n gamma_n exp(-t/tau_n)]``
    and a stored energy ``W(e)`` with ``W''(0) = K~``.

    Parameters
    ----------
    spec : Prony
        Relaxation times and weights (``gamma0``, ``gamma_n``).  An arm of weight 0 is
        no arm: a link of this material carries no internal variable for it.
    modulus : float, optional
        The instantaneous modulus ``K~ > 0``; default the spectrum's own
        (``spec.modulus``, 1 for ``Prony.paper()``).  ``spec`` is kept at this modulus.
    energy : {"quadratic", "fung"} or ElasticLaw or sympy.Expr
        Stored energy ``W(e)``, in the symbols ``e`` and ``K`` (the modulus).
    b : float, optional
        Fung's stiffening exponent (``energy="fung"`` only; default 10).

    Raises
    ------
    ValueError
        Naming the parameter: a ``spec`` that is not a ``Prony``, a modulus that is not
        finite and positive, ``b`` with an energy other than ``"fung"``, an energy with
        ``W''(0) != modulus``.
    """

    spec: Prony
    modulus: float | None = None
    energy: str | ElasticLaw = "quadratic"
    b: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.spec, Prony):
            raise ValueError(f"spec must be a Prony spectrum, got {type(self.spec).__name__}")
        modulus = self.spec.modulus if self.modulus is None else self.modulus
        if isinstance(modulus, bool) or not isinstance(modulus, (int, float, np.floating,
                                                                 np.integer)):
            raise ValueError(f"modulus must be a positive number, got {modulus!r}")
        modulus = check_positive("modulus", modulus)
        object.__setattr__(self, "modulus", modulus)
        if modulus != self.spec.modulus:
            object.__setattr__(self, "spec", replace(self.spec, modulus=modulus))
        if self.b is not None:
            if self.energy != "fung":
                raise ValueError(f"b is Fung's exponent: it needs energy='fung', got "
                                 f"energy={self.energy!r}")
            law = Fung(self.b)
        else:
            law = elastic_law(self.energy)
        object.__setattr__(self, "energy", law)
        law.check_modulus(modulus)  # W''(0) = K~, before any work

    @property
    def arms(self) -> tuple[np.ndarray, np.ndarray]:
        """``(taus, gammas)`` of the arms that carry stress (``gamma_n > 0``)."""
        active = self.spec.gammas > 0
        return self.spec.taus[active], self.spec.gammas[active]

    @property
    def n_arms(self) -> int:
        """Internal variables per link of this material."""
        return int(np.count_nonzero(self.spec.gammas > 0))

    def same_law(self, other: "Material") -> bool:
        """Whether the two materials are the same link law (same active arms, modulus
        and energy): links of both can share one block."""
        (t1, g1), (t2, g2) = self.arms, other.arms
        same_energy = (self.energy.key == other.energy.key  # without sympy when equal
                       or self.energy.energy == other.energy.energy)
        return (self.modulus == other.modulus and same_energy
                and np.array_equal(t1, t2) and np.array_equal(g1, g2))

    def __repr__(self) -> str:
        return (f"Material({self.n_arms} arms, modulus={self.modulus:g}, "
                f"energy={self.energy.name})")


def _link_indices(links, n_links: int, entry: int) -> np.ndarray:
    """Link indices from an index array or a boolean mask over all links."""
    where = f"spec (the materials), entry {entry}"
    arr = np.asarray(links)
    if arr.ndim != 1:
        raise ValueError(f"{where}: the links must be a 1-D index array or a boolean mask "
                         f"of length n_links={n_links}, got shape {arr.shape}")
    if arr.dtype == bool:
        if arr.size != n_links:
            raise ValueError(f"{where}: a boolean link mask must have length "
                             f"n_links={n_links}, got {arr.size}")
        return np.flatnonzero(arr)
    if arr.size == 0:
        raise ValueError(f"{where}: no links (an empty list)")
    if not np.issubdtype(arr.dtype, np.integer):
        raise ValueError(f"{where}: link indices must be integers, got dtype {arr.dtype}")
    bad = arr[(arr < 0) | (arr >= n_links)]
    if bad.size:
        raise ValueError(f"{where}: link index {int(bad[0])} is out of range "
                         f"0..{n_links - 1}")
    return arr.astype(np.int64)


def resolve_materials(spec, energy, n_links: int) -> tuple[tuple[np.ndarray, Material], ...]:
    """A scene's materials as ``((links, Material), ...)``: every link in exactly one
    entry, equal laws merged, links sorted within an entry, entries in order of their
    first link.

    ``spec`` is a ``Prony`` (with ``energy``: one material on every link), a
    :class:`Material`, or a list of ``(link_indices, Material)`` pairs (``link_indices``
    an index array or a boolean mask over the links).
    """
    if isinstance(spec, Prony):
        mat = Material(spec, spec.modulus, "quadratic" if energy is None else energy)
        return ((np.arange(n_links), mat),)
    if energy is not None:
        raise ValueError("energy: a Material carries its own energy; pass "
                         "kn.Material(spec, energy=...) instead of energy=")
    if isinstance(spec, Material):
        return ((np.arange(n_links), spec),)
    if not isinstance(spec, (list, tuple)):
        raise ValueError(f"spec must be a Prony spectrum, a Material or a list of "
                         f"(link_indices, Material) pairs, got {type(spec).__name__}")
    if len(spec) == 0:
        raise ValueError("spec (the materials): an empty list; every link needs a material")
    owner = np.full(n_links, -1, dtype=np.int64)
    laws: list[Material] = []
    for entry, pair in enumerate(spec):
        if not (isinstance(pair, (list, tuple)) and len(pair) == 2
                and isinstance(pair[1], Material)):
            raise ValueError(f"spec (the materials), entry {entry}: expected a pair "
                             f"(link_indices, Material), got {pair!r}")
        idx = _link_indices(pair[0], n_links, entry)
        if np.unique(idx).size != idx.size:
            srt = np.sort(idx)
            dup = int(srt[np.flatnonzero(np.diff(srt) == 0)[0]])
            raise ValueError(f"spec (the materials), entry {entry}: link {dup} is listed "
                             "twice")
        taken = idx[owner[idx] >= 0]
        if taken.size:
            raise ValueError(f"spec (the materials): link {int(taken[0])} is given twice "
                             f"(entries {int(owner[taken[0]])} and {entry})")
        owner[idx] = entry
        laws.append(pair[1])
    missing = np.flatnonzero(owner < 0)
    if missing.size:
        shown = ", ".join(map(str, missing[:8].tolist())) + (", ..." if missing.size > 8 else "")
        raise ValueError(f"spec (the materials): {missing.size} link(s) have no material: "
                         f"links {shown}")
    # Merge entries with the same law (the first of them names the merged one).
    canon = list(range(len(laws)))
    for i in range(len(laws)):
        for j in range(i):
            if canon[j] == j and laws[i].same_law(laws[j]):
                canon[i] = j
                break
    group = np.asarray(canon)[owner]
    order = sorted(set(canon), key=lambda g: int(np.flatnonzero(group == g)[0]))
    return tuple((np.flatnonzero(group == g), laws[g]) for g in order)
