"""A scene: network + spectrum + load + constitutive choices, validated and immutable.

A scene carries only what it needs: ``dim`` follows the network (1-D scenes carry
scalars), linear strain has no geometric stiffness (its kernels are constant and the
Jacobian is assembled once), and a spectrum with no active arm carries no internal
variables at all.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .checks import check_choice, check_time
from .inertia import nodal_values
from .elastic import ElasticLaw, elastic_law
from .groups import CONTROLS, GroupedLoad, LoadGroup, resolve_groups
from .loads import Load
from .material import Material, resolve_materials
from .network import Network
from .spectrum import Prony
from .strain import STRAINS

__all__ = ["Scene", "CONTROLS"]


@dataclass(frozen=True, eq=False)
class Scene:
    """What to simulate.

    Parameters
    ----------
    net : Network
        The network (``kn.device()``, ``kn.chain(n)``, ``kn.lattice(nx, ny)``).
    spec : Prony or Material or list of (link_indices, Material)
        The link law: one spectrum (with ``energy``) or one :class:`Material` for every
        link, or per-link materials as ``(link_indices, Material)`` pairs (each link in
        exactly one; ``link_indices`` an index array or a boolean mask over the links).
        After construction ``spec`` and ``energy`` are the one material's spectrum and
        elastic law when every link has the same law (whatever form it was given in).
        In a multi-material scene ``energy`` is ``None`` and ``spec`` is
        :attr:`materials` (so ``dataclasses.replace(scene, ...)`` rebuilds it).
    load : Load or list of LoadGroup
        A Load: force per loaded node (``control="force"``) or prescribed displacement
        of the loaded nodes along the load direction (``control="displacement"``).
        A list of :class:`~kelvinnet.LoadGroup`: loads per node, each group with its
        own nodes, direction (or vectors), history and control (then ``control`` is
        not given).  One group with a direction is today's scene on that group's
        nodes and direction (``scene.net`` is the network with them as ``loaded`` and
        ``direction``); two or more, or vectors per node, make ``scene.load`` a
        :class:`~kelvinnet.model.groups.GroupedLoad` whose value is one number per
        group, and ``scene.control`` the first group's control (what
        ``Solution.response`` means).
    strain : {"linear", "green", "stretch"}
    energy : {"quadratic", "fung"} or ElasticLaw or sympy.Expr, optional
        Stored energy ``W(e)`` (default quadratic) when ``spec`` is a ``Prony``;
        ``W''(0)`` must equal ``spec.modulus``.  A :class:`Material` carries its own.
    control : {"force", "displacement"}, default "force"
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
    spec: Prony | Material | list
    load: Load
    strain: str = "linear"
    energy: str | ElasticLaw | None = None
    control: str | None = None
    t_end: float = 80.0
    mass: float | np.ndarray | None = None
    damping: float | np.ndarray | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.net, Network):
            raise ValueError(f"net must be a Network, got {type(self.net).__name__}")
        if isinstance(self.load, (list, tuple, LoadGroup)):
            self._take_groups()
        elif self.control is None:
            object.__setattr__(self, "control", "force")
        if not isinstance(self.load, Load):
            raise ValueError(f"load must be a Load (Step, OnOff, Cosine, Triangle, Table), got {self.load!r}")
        check_choice("strain", self.strain, STRAINS)
        check_choice("control", self.control, CONTROLS)
        self._set_materials()
        object.__setattr__(self, "t_end", check_time("t_end", self.t_end))
        for name in ("mass", "damping"):
            object.__setattr__(self, name, nodal_values(name, getattr(self, name),
                                                        self.net.n_nodes))
        if self.control == "displacement" and self.groups is None:
            axis = np.flatnonzero(self.net.direction)
            if axis.size != 1:
                raise ValueError("control='displacement' needs a load direction along one axis")
        self._check_anchored()
        if self.uniform:
            # Validate W''(0) = K~ now, before any solve (the kernels are derived by the
            # assembly); a Material checked its own.
            self.energy.check_modulus(self.spec.modulus)

    def _set_materials(self) -> None:
        """Resolve ``spec``/``energy`` into :attr:`materials`; a scene whose links all
        have one law keeps ``spec``/``energy`` as that law (today's scene exactly)."""
        if isinstance(self.spec, Prony):
            # the one-spectrum scene: no Material in between, today's path
            object.__setattr__(self, "energy", elastic_law(
                "quadratic" if self.energy is None else self.energy))
            object.__setattr__(self, "_materials", None)
            return
        mats = resolve_materials(self.spec, self.energy, self.net.n_links)
        object.__setattr__(self, "_materials", mats if len(mats) > 1 else None)
        if len(mats) == 1:
            object.__setattr__(self, "spec", mats[0][1].spec)
            object.__setattr__(self, "energy", mats[0][1].energy)
        else:
            object.__setattr__(self, "spec", mats)
            object.__setattr__(self, "energy", None)

    def _take_groups(self) -> None:
        """Resolve load groups; one group with a direction becomes today's scene."""
        if self.control is not None:
            raise ValueError("control: with load groups each group has its own control; "
                             "do not pass control to the Scene")
        groups = resolve_groups(self.load, self.net)
        source = self.load if isinstance(self.load, (list, tuple)) else [self.load]
        if len(groups) == 1 and source[0].vectors is None:
            g = groups[0]
            net = dataclasses.replace(self.net, loaded=g.nodes, direction=g.unit[0])
            for field, value in (("net", net), ("load", g.history), ("control", g.control)):
                object.__setattr__(self, field, value)
            return
        object.__setattr__(self, "load", GroupedLoad(groups))
        object.__setattr__(self, "control", groups[0].control)

    @property
    def groups(self):
        """The resolved load groups (:class:`~kelvinnet.model.groups.ResolvedGroup`), or
        ``None`` for a scene with one load on ``net.loaded`` along ``net.direction``."""
        return self.load.groups if isinstance(self.load, GroupedLoad) else None

    def held_dofs(self) -> np.ndarray:
        """Clamped or prescribed degrees of freedom, a boolean ``(n_nodes, dim)`` mask."""
        dofs = self.net.fixed.copy()
        if self.groups is not None:
            for g in self.groups:
                if g.control == "displacement":
                    dofs[g.dof_node, g.dof_axis] = True
        elif self.control == "displacement":
            dofs[self.net.loaded, np.flatnonzero(self.net.direction)[0]] = True
        return dofs

    @property
    def prescribes(self) -> bool:
        """Whether some degree of freedom is displacement-controlled."""
        if self.groups is not None:
            return "displacement" in self.load.controls
        return self.control == "displacement"

    def _check_anchored(self) -> None:
        """Every part of the network must reach a clamped (or, under displacement
        control, a prescribed) node through links, and its held degrees of freedom must
        stop every rigid-body motion (translations and rotations, each named in the
        error): a part free to move rigidly has no unique equilibrium (its tangent
        stiffness is singular at the reference state).  A network that is a mechanism
        without a free rigid motion is found at run time (``FailureReason.SINGULAR``)."""
        dofs = self.held_dofs()
        label = self.net.components()
        floating = self.net.floating_nodes(dofs.any(axis=1), label)
        if floating.size:
            shown = ", ".join(map(str, floating[:8].tolist())) + (", ..." if floating.size > 8 else "")
            raise ValueError(
                f"net: {floating.size} node(s) have no path through links to a clamped "
                f"node{' or the prescribed nodes' if self.prescribes else ''} "
                f"(a floating part, free to move as a rigid body): nodes {shown}")
        # An anchored part can still move rigidly (a 3-D block clamped along z only, or
        # at one node): the tangent is singular at the reference state for every strain.
        free = self.net.free_rigid_modes(dofs, label)
        if free:
            held = "clamped" + (" or prescribed" if self.prescribes else "")
            raise ValueError(f"net: the {held} degrees of freedom leave rigid-body modes "
                             f"free: {'; '.join(free)}")

    # -- what the scene needs -----------------------------------------------------
    @property
    def dim(self) -> int:
        return self.net.dim

    @property
    def uniform(self) -> bool:
        """Whether every link has the same law (``spec``, ``energy``)."""
        return self._materials is None

    @property
    def materials(self) -> tuple[tuple[np.ndarray, Material], ...]:
        """``((link_indices, Material), ...)``: every link in exactly one entry, equal
        laws merged (one entry for a one-material scene)."""
        if self._materials is None:
            return ((np.arange(self.net.n_links), Material(self.spec, self.spec.modulus,
                                                           self.energy)),)
        return self._materials

    @property
    def n_q(self) -> int:
        """Internal variables of the whole scene (one per link and active arm)."""
        if self.uniform:
            return self.net.n_links * self.n_arms
        return int(sum(links.size * mat.n_arms for links, mat in self.materials))

    @cached_property
    def arms(self) -> tuple[np.ndarray, np.ndarray]:
        """``(taus, gammas)`` of the arms that carry stress (``gamma_n > 0``); one-material
        scenes only (see :attr:`materials`)."""
        if not self.uniform:
            raise ValueError("a multi-material scene has no one spectrum: see "
                             "scene.materials")
        active = self.spec.gammas > 0
        return self.spec.taus[active], self.spec.gammas[active]

    @property
    def n_arms(self) -> int:
        """Internal variables per link (0 for a purely elastic scene); one-material
        scenes only."""
        return int(self.arms[0].size)

    @cached_property
    def dynamic(self) -> bool:
        """Whether a free degree of freedom has mass or damping (the scene then carries
        velocities or first-order displacement rows: :mod:`kelvinnet.model.inertia`);
        ``False`` is the overdamped model, integrated exactly as without them."""
        if self.mass is None and self.damping is None:
            return False
        # clamped and prescribed dofs (of every displacement group) carry no mass
        moving = (~self.held_dofs()).any(axis=1)  # nodes with a free degree of freedom
        return any(v is not None and bool(np.any(v[moving] > 0))
                   for v in (self.mass, self.damping))

    @property
    def geometric(self) -> bool:
        """Whether the tangent carries geometric stiffness (strain not linear)."""
        return self.strain != "linear"

    def summary(self) -> str:
        if not self.uniform:
            laws = "; ".join(f"{links.size} links: {mat!r}" for links, mat in self.materials)
            return (f"{self.net!r}, {len(self.materials)} materials ({laws}), "
                    f"strain={self.strain}, control={self._controls()}, t_end={self.t_end:g}"
                    + (", with mass/damping" if self.dynamic else ""))
        return (f"{self.net!r}, {self.spec.n_arms} arms, strain={self.strain}, "
                f"energy={self.energy.name}, control={self._controls()}, t_end={self.t_end:g}"
                + (", with mass/damping" if self.dynamic else ""))

    def _controls(self) -> str:
        if self.groups is None:
            return str(self.control)
        return "[" + ", ".join(self.load.controls) + "] (load groups)"
