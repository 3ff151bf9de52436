"""The errors every layer may raise: a plain record at the bottom of the package.

Bad input is a :class:`ValueError` naming the parameter, raised before any work; a
solver that cannot continue raises :class:`SolverError`, which names the time reached
and carries a machine-readable :class:`FailureReason` besides its message, so that
callers (the benchmark, the command line) never match message text.  A run too big
for the machine is refused before any work with :class:`InsufficientMemory`, which is
both a ``ValueError`` (the scene or its outputs are too large: change them) and a
``MemoryError`` (what it would otherwise have become, minutes later).
"""

from __future__ import annotations

from enum import Enum

__all__ = ["FailureReason", "SolverError", "InsufficientMemory"]


class FailureReason(str, Enum):
    """Why a solver stopped."""

    STEP_LIMIT = "step_limit"                #: the integrator's step budget ran out
    NEWTON = "newton_failure"                #: a nonlinear solve did not converge
    ERROR_TEST = "error_test"                #: repeated error-test failures (step too small)
    STALL = "stall"                          #: no progress in time (step size underflow)
    WALL_TIME = "wall_time_budget"           #: the caller's wall-time budget ran out
    NOT_POSITIVE_DEFINITE = "not_positive_definite"  #: a Cholesky met a non-SPD system
    SINGULAR = "singular"                    #: a singular tangent (mechanism, floating part)
    TOO_MUCH_ACCURACY = "too_much_accuracy"  #: the tolerances ask for more than doubles hold
    NON_FINITE = "non_finite"                #: a non-finite value appeared
    MEMORY_LIMIT = "memory_limit"            #: refused before it started: too much memory
    INTERRUPTED = "interrupted"              #: stopped by the user (not raised as SolverError)
    OTHER = "integrator"                     #: any other integrator failure


class SolverError(RuntimeError):
    """A solver could not continue; the message names the time reached and the cause.

    Attributes
    ----------
    t : float
        The model time the solver had reached.
    reason : FailureReason
        Why it stopped, for programs; the message says it for people.
    """

    def __init__(self, message: str, t: float, reason: FailureReason | str = FailureReason.OTHER):
        super().__init__(message)
        self.t = t
        self.reason = FailureReason(reason)


class InsufficientMemory(ValueError, MemoryError):
    """A solve would need more memory than the machine has available; raised before
    any work, with the estimate and what is available in the message.

    Attributes
    ----------
    needed : int
        Estimated peak bytes of the solve.
    available : int
        Bytes available when it was refused (``MemAvailable`` of ``/proc/meminfo``).
    """

    def __init__(self, message: str, needed: int, available: int):
        super().__init__(message)
        self.needed, self.available = int(needed), int(available)
