"""From a scene to global arrays: the residual, the CSC sparsity and Jacobian scatter
(:mod:`.system`; per-link materials in blocks of one law each, :mod:`.blocks`), the
factorizations of the displacement system (:mod:`.factor`; the compiled supernodal
sparse Cholesky for repeated refactorization, :mod:`.sparse_ldl`), the
law-independent compiled linear algebra (:mod:`.compiled`) and large output arrays
(:mod:`.memory`).  Imports only :mod:`kelvinnet.model` and :mod:`kelvinnet.symbolic`.
"""

from .system import Assembly

__all__ = ["Assembly"]
