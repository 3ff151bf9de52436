"""kelvinnet: quasi-linear viscoelastic networks of modified Kelvin devices.

Fading-memory (Prony) integrals are rewritten exactly as internal-variable ODEs and the
network becomes a sparse semi-explicit index-1 DAE, integrated by SUNDIALS IDA with a
sympy-generated sparse Jacobian.
"""

from importlib import import_module as _import_module
from typing import TYPE_CHECKING

from .model.elastic import ElasticLaw, Energy, Fung, Quadratic
from .model.material import Material
from .model.groups import LoadGroup
from .model.loads import Cosine, Load, OnOff, Step, Table, Triangle
from .model.network import Network, chain, device, lattice, lattice3d
from .model.keep import Keep, Kept
from .model.scene import Scene
from .model import select
from .errors import FailureReason, InsufficientMemory, SolverError
from .solution import Solution, SolveStats
from .solve import METHODS, solve
from .model.spectrum import Prony

if TYPE_CHECKING:
    from .analysis.crosscheck import CrossCheck, crosscheck
    from .model.kernels import BoxSpectrum, PronyKernel, fit_prony
    from .model.measured import MasterCurve, example_path
    from .solvers.stepper import StepState, Stepper

#: Public names whose modules are imported on first use, not with the package: a
#: script that only solves never needs them (a fresh process's import time).
_LAZY = {"CrossCheck": ".analysis.crosscheck", "crosscheck": ".analysis.crosscheck",
         "BoxSpectrum": ".model.kernels", "PronyKernel": ".model.kernels",
         "fit_prony": ".model.kernels", "MasterCurve": ".model.measured",
         "example_path": ".model.measured", "Stepper": ".solvers.stepper",
         "StepState": ".solvers.stepper"}

__all__ = [
    "Prony", "MasterCurve", "example_path", "ElasticLaw", "Quadratic", "Fung", "Energy",
    "Network", "device", "chain", "lattice", "lattice3d", "select",
    "Load", "Step", "OnOff", "Cosine", "Triangle", "Table", "LoadGroup",
    "Scene", "Material", "Keep", "Kept", "solve", "METHODS", "Solution", "SolveStats",
    "SolverError", "FailureReason", "InsufficientMemory", "Stepper", "StepState",
    "BoxSpectrum", "PronyKernel", "fit_prony", "crosscheck", "CrossCheck",
]
__version__ = "0.1.0"


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module 'kelvinnet' has no attribute {name!r}")
    value = getattr(_import_module(module, __name__), name)
    globals()[name] = value  # found directly from now on
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
