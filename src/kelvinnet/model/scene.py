"""A scene: network + spectrum + load + constitutive choices, validated and immutable.

A scene carries only what it needs: ``dim`` follows the network (1-D scenes carry
scalars), linear strain has no geometric stiffness (its kernels are constant and the
Jacobian is assembled once), and a spectrum with no active arm carries no internal
variables at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .checks import check_choice, check_time
from .inertia import nodal_values
from .elastic import ElasticLaw, elastic_law
from .loads import Load
from .network import Network
from .spectrum import Prony
from .strain import STRAINS

__all__ = ["Scene", "CONTROLS"]

CONTROLS = ("force", "displacement")


@dataclass(frozen=True, eq=False)
class Scene:
    """What to simulate.

    Parameters
    ----------
    net : Network
        The network (``kn.device()``, ``kn.chain(n)``, ``kn.lattice(nx, ny)``).
    spec : Prony
        The relaxation spectrum shared by every link.
    load : Load
        Force per loaded node (``control="force"``) or prescribed displacement of the
        loaded nodes along the load direction (``control="displacement"``).
    strain : {"linear", "green", "stretch"}
    energy : {"quadratic", "fung"} or ElasticLaw or sympy.Expr
        Stored energy ``W(e)``; ``W''(0)`` must equal ``spec.modulus``.
    control : {"force", "displacement"}
    t_end : float
        End of the simulated interval ``[0, t_end]``.
    mass : float or array_like, optional
        Nodal mass (one value, or one per node), ``>= 0``; every free degree of
        freedom of a node with positive mass carries a velocity unknown and obeys
        ``m x'' + c x' + f_int = F``.  Clamped and prescribed degrees of freedom
        carry none.  ``None`` (default): the overdamped model.
    damping : float or array_like, optional
        Linear viscous damping to ground per node (one value, or one per node),
        ``>= 0``: the force ``-c x'`` on each free degree of freedom.  On a massless
        node it makes the equilibrium row first-order, ``c x' + f_int = F``.
    """

    net: Network
    spec: Prony
    load: Load
    strain: str = "linear"
    energy: str | ElasticLaw = "quadratic"
    control: str = "force"
    t_end: float = 80.0
    mass: float | np.ndarray | None = None
    damping: float | np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.net, Network):
            raise ValueError(f"net must be a Network, got {type(self.net).__name__}")
        if not isinstance(self.spec, Prony):
            raise ValueError(f"spec must be a Prony spectrum, got {type(self.spec).__name__}")
        if not isinstance(self.load, Load):
            raise ValueError(f"load must be a Load (Step, OnOff, Cosine, Triangle, Table), got {self.load!r}")
        check_choice("strain", self.strain, STRAINS)
        check_choice("control", self.control, CONTROLS)
        object.__setattr__(self, "energy", elastic_law(self.energy))
        object.__setattr__(self, "t_end", check_time("t_end", self.t_end))
        for name in ("mass", "damping"):
            object.__setattr__(self, name, nodal_values(name, getattr(self, name),
                                                        self.net.n_nodes))
        if self.control == "displacement":
            axis = np.flatnonzero(self.net.direction)
            if axis.size != 1:
                raise ValueError("control='displacement' needs a load direction along one axis")
        self._check_anchored()
        # Validate W''(0) = K~ now, before any solve (the kernels are derived by the assembly).
        self.energy.for_modulus(self.spec.modulus)

    def _check_anchored(self) -> None:
        """Every part of the network must reach a clamped (or, under displacement
        control, a prescribed) node through links, and its held degrees of freedom must
        stop every rigid-body motion (translations and rotations, each named in the
        error): a part free to move rigidly has no unique equilibrium (its tangent
        stiffness is singular at the reference state).  A network that is a mechanism
        without a free rigid motion is found at run time (``FailureReason.SINGULAR``)."""
        dofs = self.net.fixed.copy()
        if self.control == "displacement":
            dofs[self.net.loaded, np.flatnonzero(self.net.direction)[0]] = True
        label = self.net.components()
        floating = self.net.floating_nodes(dofs.any(axis=1), label)
        if floating.size:
            shown = ", ".join(map(str, floating[:8].tolist())) + (", ..." if floating.size > 8 else "")
            raise ValueError(
                f"net: {floating.size} node(s) have no path through links to a clamped "
                f"node{' or the prescribed nodes' if self.control == 'displacement' else ''} "
                f"(a floating part, free to move as a rigid body): nodes {shown}")
        # An anchored part can still move rigidly (a 3-D block clamped along z only, or
        # at one node): the tangent is singular at the reference state for every strain.
        free = self.net.free_rigid_modes(dofs, label)
        if free:
            held = "clamped" + (" or prescribed" if self.control == "displacement" else "")
            raise ValueError(f"net: the {held} degrees of freedom leave rigid-body modes "
                             f"free: {'; '.join(free)}")

    # -- what the scene needs -----------------------------------------------------
    @property
    def dim(self) -> int:
        return self.net.dim

    @cached_property
    def arms(self) -> tuple[np.ndarray, np.ndarray]:
        """``(taus, gammas)`` of the arms that carry stress (``gamma_n > 0``)."""
        active = self.spec.gammas > 0
        return self.spec.taus[active], self.spec.gammas[active]

    @property
    def n_arms(self) -> int:
        """Internal variables per link (0 for a purely elastic scene)."""
        return int(self.arms[0].size)

    @cached_property
    def dynamic(self) -> bool:
        """Whether a free degree of freedom has mass or damping (the scene then carries
        velocities or first-order displacement rows: :mod:`kelvinnet.model.inertia`);
        ``False`` is the overdamped model, integrated exactly as without them."""
        if self.mass is None and self.damping is None:
            return False
        free = ~self.net.fixed
        if self.control == "displacement":
            free[self.net.loaded, np.flatnonzero(self.net.direction)[0]] = False
        moving = free.any(axis=1)  # nodes with a free degree of freedom
        return any(v is not None and bool(np.any(v[moving] > 0))
                   for v in (self.mass, self.damping))

    @property
    def geometric(self) -> bool:
        """Whether the tangent carries geometric stiffness (strain not linear)."""
        return self.strain != "linear"

    def summary(self) -> str:
        return (f"{self.net!r}, {self.spec.n_arms} arms, strain={self.strain}, "
                f"energy={self.energy.name}, control={self.control}, t_end={self.t_end:g}"
                + (", with mass/damping" if self.dynamic else ""))
