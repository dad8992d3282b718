"""Thesis 4.2 (4.1)-(4.4): inertias of the motor fork and the payload from the part tables, J with offsets."""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Iterable, Literal, Mapping, Sequence, cast

import numpy as np

from smpc.errors import ValidationError
from smpc.validation import real_scalar

PartShape = Literal["box", "triangular_prism", "cylinder", "sphere"]
_SHAPES = ("box", "triangular_prism", "cylinder", "sphere")

ALUMINIUM_DENSITY: float = 2710.0
"""Aluminium density rho_al [kg/m^3] (Table 4.1); Table 4.7's masses imply it for P1-P3 too."""

J_HUB: float = 1.41e-6
"""Motor rotor inertia J_hub [kg m^2] (Table 4.1, motor datasheet)."""


@dataclass(frozen=True)
class RigidPart:
    """One homogeneous part of the fork or payload (thesis 4.2).

    The rotation axis is parallel to Z; ``a``, ``b``, ``c`` are the edges
    parallel to X, Y, Z (Table 4.2 convention).

    Parameters
    ----------
    name : str
        Label (``"F1"``, ``"P2"``, ``"air-pad"``, ...).
    shape : {"box", "triangular_prism", "cylinder", "sphere"}
        ``box``: rectangular parallelepiped a x b x c, inertia (4.2).
        ``triangular_prism``: right-triangle prism, thickness ``a`` along X,
        triangle legs ``b`` (Y) and ``c`` (Z), gross volume ``abc/2``,
        inertia (4.3). ``cylinder``: axis parallel to Z, ``a`` = diameter,
        ``c`` = height (``b`` ignored, pass ``a``). ``sphere``: ``a`` = diameter
        (``b``, ``c`` ignored, pass ``a``).
    a, b, c : float
        Edges / diameter / height [m], > 0.
    x, y : float
        Centre-of-mass coordinates in the plane normal to the axis [m]
        (Table 4.4 / 4.8); ``r = sqrt(x^2 + y^2)`` is (4.1) for an axis at the origin.
    z : float
        Centre-of-mass coordinate along the axis [m] (Table 4.4; not used for J).
    removed_volume : float
        Volume of cavities and grooves subtracted from the gross volume [m^3].
        As in the thesis, the cavity lowers the mass but the shape factor of
        (4.2)/(4.3) is kept (the part's centroidal inertia is computed with the
        reduced mass and the outer edges).
    mass : float or None
        Measured mass [kg]; ``None`` (default) means ``density * volume``.
    """

    name: str
    shape: PartShape
    a: float
    b: float
    c: float
    x: float
    y: float
    z: float = 0.0
    removed_volume: float = 0.0
    mass: float | None = None

    def __post_init__(self) -> None:
        if self.shape not in _SHAPES:
            raise ValidationError("shape", f"expected one of {_SHAPES}, got {self.shape!r}")
        for f in ("a", "b", "c"):
            object.__setattr__(self, f, real_scalar(f, getattr(self, f), positive=True))
        for f in ("x", "y", "z"):
            object.__setattr__(self, f, real_scalar(f, getattr(self, f)))
        rv = real_scalar("removed_volume", self.removed_volume, nonnegative=True)
        if rv >= self.gross_volume:
            raise ValidationError("removed_volume", f"must be smaller than the gross volume {self.gross_volume:.6g} m^3, got {rv}")
        object.__setattr__(self, "removed_volume", rv)
        if self.mass is not None:
            object.__setattr__(self, "mass", real_scalar("mass", self.mass, positive=True))

    @property
    def gross_volume(self) -> float:
        """Volume of the full shape before cavities [m^3]."""
        if self.shape == "box":
            return self.a * self.b * self.c
        if self.shape == "triangular_prism":
            return self.a * self.b * self.c / 2.0
        if self.shape == "cylinder":
            return math.pi * self.a**2 / 4.0 * self.c
        return math.pi * self.a**3 / 6.0

    @property
    def volume(self) -> float:
        """Net volume ``gross_volume - removed_volume`` [m^3] (the V_gamma rules of 4.2.1)."""
        return self.gross_volume - self.removed_volume

    @property
    def radius(self) -> float:
        """Distance of the centre of mass from an axis through the origin [m], (4.1)."""
        return math.hypot(self.x, self.y)


def half_cylinder_volume(radius: float, length: float) -> float:
    """Volume ``pi r^2 c / 2`` [m^3] of a half-cylindrical cavity (fork parts F1, F5, F6, F7)."""
    r = real_scalar("radius", radius, positive=True)
    c = real_scalar("length", length, positive=True)
    return math.pi * r**2 * c / 2.0


def parallelepiped_inertia(mass: float, a: float, b: float) -> float:
    """Centroidal inertia of a rectangular parallelepiped about an axis parallel to c, (4.2).

    ``J = m (a^2 + b^2) / 12`` [kg m^2]; ``mass`` [kg], edges ``a``, ``b`` [m].
    """
    m = real_scalar("mass", mass, positive=True)
    a = real_scalar("a", a, positive=True)
    b = real_scalar("b", b, positive=True)
    return m * (a**2 + b**2) / 12.0


def triangular_prism_inertia(mass: float, a: float, b: float) -> float:
    """Centroidal inertia of a right-triangle prism about the Z axis, (4.3).

    ``J = m (a^2/2 + b^2/3) / 6`` [kg m^2]: the prism has thickness ``a``
    along X (x in [-a/2, a/2]), its triangle lies in the (Y, Z) plane with the
    leg ``b`` along Y (y in [-b/3, 2b/3]) and the leg ``c`` along Z
    (z from -c/3 up to the hypotenuse ``z = -c y / b + c/3``); ``c`` drops out.
    Equivalently ``m a^2 / 12 + m b^2 / 18``.
    """
    m = real_scalar("mass", mass, positive=True)
    a = real_scalar("a", a, positive=True)
    b = real_scalar("b", b, positive=True)
    return m * (a**2 / 2.0 + b**2 / 3.0) / 6.0


def cylinder_inertia(mass: float, diameter: float) -> float:
    """Solid cylinder about its own axis: ``J = m r^2 / 2`` [kg m^2] (air pad, 4.2.2)."""
    m = real_scalar("mass", mass, positive=True)
    d = real_scalar("diameter", diameter, positive=True)
    return 0.5 * m * (d / 2.0) ** 2


def sphere_inertia(mass: float, diameter: float) -> float:
    """Solid sphere about a diameter: ``J = 2/5 m r^2`` [kg m^2] (steel sphere, 4.2.2)."""
    m = real_scalar("mass", mass, positive=True)
    d = real_scalar("diameter", diameter, positive=True)
    return 0.4 * m * (d / 2.0) ** 2


def steiner(J_bar: float, mass: float, r: float) -> float:
    """Huygens-Steiner theorem (4.4): ``J = J_bar + m r^2`` [kg m^2] about an axis at distance ``r`` [m]."""
    J_bar = real_scalar("J_bar", J_bar, nonnegative=True)
    m = real_scalar("mass", mass, positive=True)
    r = real_scalar("r", r, nonnegative=True)
    return J_bar + m * r**2


@dataclass(frozen=True)
class PartInertia:
    """Volume, mass and inertia of one part (a row of Tables 4.3 and 4.5).

    Attributes
    ----------
    name : str
        Part label.
    volume : float
        Net volume V [m^3].
    mass : float
        Mass m [kg] (``density * V`` or the measured mass).
    J_bar : float
        Centroidal inertia about an axis parallel to Z [kg m^2], (4.2)/(4.3)/cylinder/sphere.
    r : float
        Distance of the part's centre of mass from the reference axis [m], (4.1).
    J : float
        Inertia about the reference axis ``J_bar + m r^2`` [kg m^2], (4.4).
    """

    name: str
    volume: float
    mass: float
    J_bar: float
    r: float
    J: float


def part_inertia(part: RigidPart, density: float = ALUMINIUM_DENSITY, axis: tuple[float, float] = (0.0, 0.0)) -> PartInertia:
    """Volume, mass, centroidal inertia and axis inertia of one part.

    Parameters
    ----------
    part : RigidPart
        The part.
    density : float
        Material density [kg/m^3] used when ``part.mass`` is ``None`` (4.2.1: ``m = rho_al V``).
    axis : (float, float)
        ``(x, y)`` of the rotation axis (parallel to Z) [m]; the origin is the fork axis.

    Returns
    -------
    PartInertia
    """
    if not isinstance(part, RigidPart):
        raise ValidationError("part", f"expected a RigidPart, got {type(part).__name__}")
    rho = real_scalar("density", density, positive=True)
    ax = _axis("axis", axis)
    V = part.volume
    m = rho * V if part.mass is None else part.mass
    if part.shape == "box":
        J_bar = parallelepiped_inertia(m, part.a, part.b)
    elif part.shape == "triangular_prism":
        J_bar = triangular_prism_inertia(m, part.a, part.b)
    elif part.shape == "cylinder":
        J_bar = cylinder_inertia(m, part.a)
    else:
        J_bar = sphere_inertia(m, part.a)
    r = math.hypot(part.x - ax[0], part.y - ax[1])
    return PartInertia(part.name, V, m, J_bar, r, steiner(J_bar, m, r))


def _axis(name: str, axis: object) -> tuple[float, float]:
    try:
        ax = tuple(cast("Iterable[object]", axis))  # not iterable: the TypeError below
    except TypeError:
        raise ValidationError(name, f"expected an (x, y) pair, got {axis!r}") from None
    if len(ax) != 2:
        raise ValidationError(name, f"expected an (x, y) pair, got {len(ax)} values")
    return (real_scalar(name, ax[0]), real_scalar(name, ax[1]))


@dataclass(frozen=True)
class CompositeInertia:
    """Inertia of a body made of parts, about an axis parallel to Z.

    Attributes
    ----------
    parts : tuple of PartInertia
        Per-part rows (V, m, J_bar, r, J), in input order.
    volume : float
        Sum of the part volumes [m^3].
    mass : float
        Total mass [kg].
    com : (float, float)
        Composite centre of mass ``(x, y)`` [m] (mass-weighted mean of the parts' CoMs).
    axis : (float, float)
        Reference axis used [m].
    J : float
        Inertia about ``axis`` [kg m^2]: ``sum_i (J_bar_i + m_i |c_i - axis|^2)``.
    """

    parts: tuple[PartInertia, ...]
    volume: float
    mass: float
    com: tuple[float, float]
    axis: tuple[float, float]
    J: float

    def part(self, name: str) -> PartInertia:
        """The row of part ``name``."""
        for p in self.parts:
            if p.name == name:
                return p
        raise ValidationError("name", f"no part named {name!r}; parts are {[p.name for p in self.parts]}")


def composite_inertia(parts: Sequence[RigidPart], density: float = ALUMINIUM_DENSITY,
                      axis: tuple[float, float] | None = (0.0, 0.0)) -> CompositeInertia:
    """Sum of the parts' inertias about a common axis (4.4 applied part by part).

    Parameters
    ----------
    parts : sequence of RigidPart
        At least one part; names must be unique.
    density : float
        Density [kg/m^3] for the parts without a measured mass.
    axis : (float, float) or None
        Rotation axis ``(x, y)`` [m]; ``None`` puts it through the composite
        centre of mass (the payload's "baricentric inertia" Jp, 4.2.2).

    Returns
    -------
    CompositeInertia
    """
    parts = tuple(parts)
    if not parts:
        raise ValidationError("parts", "expected at least one part")
    for p in parts:
        if not isinstance(p, RigidPart):
            raise ValidationError("parts", f"expected RigidPart entries, got {type(p).__name__}")
    names = [p.name for p in parts]
    if len(set(names)) != len(names):
        raise ValidationError("parts", f"part names must be unique, got {names}")
    rho = real_scalar("density", density, positive=True)
    rows0 = [part_inertia(p, rho) for p in parts]
    masses = np.array([r.mass for r in rows0])
    M = float(masses.sum())
    com = (float(np.dot(masses, [p.x for p in parts]) / M), float(np.dot(masses, [p.y for p in parts]) / M))
    ax = com if axis is None else _axis("axis", axis)
    rows = tuple(part_inertia(p, rho, ax) for p in parts)
    return CompositeInertia(rows, float(sum(r.volume for r in rows)), M, com, ax, float(sum(r.J for r in rows)))


@dataclass(frozen=True)
class MotorForkInertia:
    """Result of :func:`fork_inertia` (4.2.1).

    Attributes
    ----------
    fork : CompositeInertia
        Per-part rows (Tables 4.3, 4.5) and totals about the motor axis.
    J_fork : float
        Fork inertia about the motor axis [kg m^2].
    J_hub : float
        Motor rotor inertia [kg m^2].
    J0 : float
        ``J_hub + J_fork`` [kg m^2], the hub inertia of the model.
    """

    fork: CompositeInertia
    J_fork: float
    J_hub: float
    J0: float


# --- Table 4.2 (edges a, b, c [m]) and Table 4.4 (CoM x, y, z [m]) -----------
FORK_PART_EDGES: Mapping[str, tuple[float, float, float]] = MappingProxyType({
    "F1": (0.01, 0.087, 0.015),
    "F2": (0.01, 0.0395, 0.015),
    "F3": (0.01, 0.056, 0.055),
    "F4": (0.01, 0.0395, 0.015),
    "F5": (0.01, 0.087, 0.015),
    "F6": (0.01, 0.04, 0.015),
    "F7": (0.01, 0.04, 0.015),
})
"""Table 4.2: fork part edges (a along X, b along Y, c along Z) [m]."""

FORK_PART_COM: Mapping[str, tuple[float, float, float]] = MappingProxyType({
    "F1": (-0.005, 0.0235, 0.0775),
    "F2": (-0.005, 0.080167, 0.0750),
    "F3": (-0.005, 0.0785, 0.0425),
    # printed as 0.08016 (F2 has 0.080167 and both rows print r = 0.080322):
    # kept as printed; the difference in J_F4 is 1.5e-4 relative.
    "F4": (-0.005, 0.08016, 0.0100),
    "F5": (-0.005, 0.0235, 0.0075),
    "F6": (0.005, 0.0, 0.0775),
    "F7": (0.005, 0.0, 0.0075),
})
"""Table 4.4: fork part centres of mass (x, y, z) [m] (the motor axis is Z)."""

FORK_CAVITY_R1: float = 0.005
"""Radius of the upper half-cylindrical cavity (parts F1, F6) [m], 4.2.1."""
FORK_CAVITY_R2: float = 0.003
"""Radius of the lower half-cylindrical cavity (parts F5, F7) [m], 4.2.1."""
FORK_GROOVE: tuple[float, float, float] = (0.0035, 0.05, 0.051)
"""Groove where the beam is clamped, in part F3: (a_s, b_s, c_s) [m], 4.2.1."""


def _fork_parts() -> tuple[RigidPart, ...]:
    parts = []
    for name, (a, b, c) in FORK_PART_EDGES.items():
        x, y, z = FORK_PART_COM[name]
        if name in ("F2", "F4"):          # triangular prisms, V = abc/2
            parts.append(RigidPart(name, "triangular_prism", a, b, c, x, y, z))
            continue
        if name in ("F1", "F6"):          # V = abc - pi r1^2 c / 2
            removed = half_cylinder_volume(FORK_CAVITY_R1, c)
        elif name in ("F5", "F7"):        # V = abc - pi r2^2 c / 2
            removed = half_cylinder_volume(FORK_CAVITY_R2, c)
        else:                             # F3: V = abc - a_s b_s c_s
            removed = FORK_GROOVE[0] * FORK_GROOVE[1] * FORK_GROOVE[2]
        parts.append(RigidPart(name, "box", a, b, c, x, y, z, removed))
    return tuple(parts)


FORK_PARTS: tuple[RigidPart, ...] = _fork_parts()
"""The seven fork parts of Figure 4.1 with the volume rules of 4.2.1 (screws ignored).

Note on Table 4.3 as printed: its masses follow from these rules, but three
entries of its *volume* column do not: F6 prints 5.7879e-6 m^3 (that is F7's
volume, ``6e-6 - pi 0.003^2 0.015/2``), F7 prints 5.4699e-6 (F6's is
``6e-6 - pi 0.005^2 0.015/2 = 5.4110e-6``; its printed mass 0.014664 equals
2710 x 5.4110e-6), and the fork total prints 6.2698e-5 while the parts sum to
6.4298e-5 (= 0.1742 kg / 2710). The tables here are the printed inputs, not
adjusted to those typos.
"""

# --- Table 4.6 (edges), Table 4.8 (CoM in the payload frame), 4.2.2 text ------
PAYLOAD_PART_EDGES: Mapping[str, tuple[float, float, float]] = MappingProxyType({
    "P1": (0.015, 0.04, 0.012),
    "P2": (0.012, 0.04, 0.09),
    "P3": (0.012, 0.052, 0.01),
})
"""Table 4.6: payload parallelepipeds' edges (a, b, c) [m]."""

PAYLOAD_PART_COM: Mapping[str, tuple[float, float]] = MappingProxyType({
    "P1": (0.0045, 0.02),
    "P2": (0.006, 0.02),
    "P3": (0.006, 0.066),
    "air-pad": (0.006, 0.08),
    "sphere": (0.006, 0.08),
})
"""Table 4.8: centres of mass in the payload frame (Xp, Yp) [m]."""

AIR_PAD_DIAMETER, AIR_PAD_HEIGHT, AIR_PAD_MASS = 0.025, 0.013, 0.0153
SPHERE_DIAMETER, SPHERE_MASS = 0.012, 0.0071


def _payload_parts() -> tuple[RigidPart, ...]:
    parts = [RigidPart(n, "box", a, b, c, *PAYLOAD_PART_COM[n]) for n, (a, b, c) in PAYLOAD_PART_EDGES.items()]
    parts.append(RigidPart("air-pad", "cylinder", AIR_PAD_DIAMETER, AIR_PAD_DIAMETER, AIR_PAD_HEIGHT,
                           *PAYLOAD_PART_COM["air-pad"], mass=AIR_PAD_MASS))
    parts.append(RigidPart("sphere", "sphere", SPHERE_DIAMETER, SPHERE_DIAMETER, SPHERE_DIAMETER,
                           *PAYLOAD_PART_COM["sphere"], mass=SPHERE_MASS))
    return tuple(parts)


PAYLOAD_PARTS: tuple[RigidPart, ...] = _payload_parts()
"""Payload of Figure 4.3: P1-P3 (aluminium, Table 4.7's masses are 2710 V), the
air pad (cylinder, d 0.025 m, 0.0153 kg) and the steel sphere (d 0.012 m, 0.0071 kg)."""


def fork_inertia(parts: Sequence[RigidPart] = FORK_PARTS, density: float = ALUMINIUM_DENSITY,
                 J_hub: float = J_HUB) -> MotorForkInertia:
    """Motor-fork inertia J0 = J_hub + J_fork about the motor axis (4.2.1).

    Each part: ``V`` by the cavity rules, ``m = rho_al V``, ``J_bar`` by (4.2)
    or (4.3), ``r`` by (4.1) and ``J = J_bar + m r^2`` by (4.4); ``J_fork`` is
    their sum.

    Parameters
    ----------
    parts : sequence of RigidPart
        Fork parts (default :data:`FORK_PARTS`, Tables 4.2 and 4.4).
    density : float
        Aluminium density [kg/m^3] (Table 4.1: 2710).
    J_hub : float
        Motor rotor inertia [kg m^2] (Table 4.1: 1.41e-6).
    """
    J_hub = real_scalar("J_hub", J_hub, nonnegative=True)
    fork = composite_inertia(parts, density, (0.0, 0.0))
    return MotorForkInertia(fork, fork.J, J_hub, J_hub + fork.J)


def payload_inertia(parts: Sequence[RigidPart] = PAYLOAD_PARTS, density: float = ALUMINIUM_DENSITY) -> CompositeInertia:
    """Payload inertia Jp about its own centre of mass (4.2.2).

    ``Jp = sum_i (J_bar_i + m_i |c_i - c_p|^2)`` with ``c_p`` the composite
    centre of mass of the parts (Table 4.8 coordinates). ``J_bar`` is
    ``m(a^2+b^2)/12`` for P1-P3, ``m r^2/2`` for the air pad, ``2/5 m r^2``
    for the sphere.

    Parameters
    ----------
    parts : sequence of RigidPart
        Payload parts (default :data:`PAYLOAD_PARTS`).
    density : float
        Density [kg/m^3] of the parts without a measured mass.
    """
    return composite_inertia(parts, density, None)


def total_inertia_with_offsets(J0: float, Jp: float, rho: float, L: float, D1: float, D2: float, Mp: float) -> float:
    """Total arm inertia about the motor axis with the clamp and payload offsets (4.2.2).

    ``J = J0 + Jp + rho ((D1 + L)^3 - D1^3) / 3 + Mp (D1 + L + D2)^2`` [kg m^2]:
    the beam (linear density ``rho`` [kg/m], length ``L`` [m]) starts at radius
    ``D1`` [m]; the payload (mass ``Mp`` [kg], inertia ``Jp`` [kg m^2]) has its
    centre of mass ``D2`` [m] beyond the tip.
    """
    J0 = real_scalar("J0", J0, nonnegative=True)
    Jp = real_scalar("Jp", Jp, nonnegative=True)
    rho = real_scalar("rho", rho, positive=True)
    L = real_scalar("L", L, positive=True)
    D1 = real_scalar("D1", D1, nonnegative=True)
    D2 = real_scalar("D2", D2, nonnegative=True)
    Mp = real_scalar("Mp", Mp, nonnegative=True)
    return J0 + Jp + rho * ((D1 + L) ** 3 - D1**3) / 3.0 + Mp * (D1 + L + D2) ** 2
