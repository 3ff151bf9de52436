"""The single source of truth for the link laws.

:mod:`.expressions` derives every per-link expression (strain, elastic stress, nodal
force, tangents) with sympy and lambdifies them into numpy kernels; :mod:`.loops` prints
the same expressions into compiled (numba) loops.  Imports only :mod:`kelvinnet.model`.
"""
