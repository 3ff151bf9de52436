"""kelvinnet: quasi-linear viscoelastic networks of modified Kelvin devices.

Fading-memory (Prony) integrals are rewritten exactly as internal-variable ODEs and the
network becomes a sparse semi-explicit index-1 DAE, integrated by SUNDIALS IDA with a
sympy-generated sparse Jacobian.
"""

from .analysis.crosscheck import CrossCheck, crosscheck
from .model.elastic import ElasticLaw, Energy, Fung, Quadratic
from .model.kernels import BoxSpectrum, PronyKernel, fit_prony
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
from .solvers.stepper import StepState, Stepper
from .model.spectrum import Prony
from .model.measured import MasterCurve, example_path

__all__ = [
    "Prony", "MasterCurve", "example_path", "ElasticLaw", "Quadratic", "Fung", "Energy",
    "Network", "device", "chain", "lattice", "lattice3d", "select",
    "Load", "Step", "OnOff", "Cosine", "Triangle", "Table", "LoadGroup",
    "Scene", "Material", "Keep", "Kept", "solve", "METHODS", "Solution", "SolveStats",
    "SolverError", "FailureReason", "InsufficientMemory", "Stepper", "StepState",
    "BoxSpectrum", "PronyKernel", "fit_prony", "crosscheck", "CrossCheck",
]
__version__ = "0.1.0"
