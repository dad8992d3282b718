"""Identification procedures of the thesis's chapter 4, as functions on measured data.

Each procedure takes numpy arrays (the "measurements": part dimensions, test
masses and displacements, sampled signals) and returns a frozen dataclass;
nothing here hard-codes a thesis *result*. The thesis's tables that are
*inputs* (part dimensions, centre-of-mass coordinates, cavity sizes, applied
masses) are given as module constants so the tests can rerun the thesis's
computations and compare with its printed results.

Procedures (thesis section -> functions):

4.2.1 / 4.2.2 inertia from the part tables
    :class:`RigidPart`, :func:`parallelepiped_inertia` (4.2),
    :func:`triangular_prism_inertia` (4.3), :func:`steiner` (4.4),
    :func:`part_inertia`, :func:`composite_inertia`, :func:`fork_inertia`,
    :func:`payload_inertia`, :func:`total_inertia_with_offsets`;
    input tables :data:`FORK_PARTS` (Tables 4.2, 4.4 with the cavity rules) and
    :data:`PAYLOAD_PARTS` (Tables 4.6, 4.8 and the air pad / sphere data).
4.3 Young's modulus from the cantilever test
    :func:`youngs_modulus_cantilever` (``E = F l^3 / (3 I Delta)``).
4.5 damping by the logarithmic decrement
    :func:`log_decrement` ((4.7), (4.8) and the exact relation).
4.4 natural frequencies from a swept sine
    :func:`linear_chirp`, :func:`h1_frequency_response`, :func:`find_resonances`,
    :func:`identify_resonances`.
2.3.1 / 4.4 linear sensor calibration
    :func:`fit_linear` (``y = theta1 x + theta2`` by least squares).
4.6 Coulomb friction from the equivalent damping of a free hub oscillation
    :class:`FreeDecayExperiment`, :func:`equivalent_damping`,
    :func:`identify_coulomb_friction`.

All quantities are SI (m, kg, s, N, N m, Pa, rad) unless a name says otherwise
(``*_hz``, ``*_db``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import Literal, Mapping, Protocol, Sequence

import numpy as np
import scipy.interpolate
import scipy.optimize
import scipy.signal
from numpy.typing import ArrayLike, NDArray

from plants.flexible_arm.actuator import TorqueSaturation
from plants.flexible_arm.dynamics import ArmDynamics, OpenLoopTrajectory, simulate_open_loop
from plants.flexible_arm.friction import KarnoppFriction
from plants.flexible_arm.model import ArmModel
from smpc.errors import ValidationError
from smpc.validation import positive_int, real_scalar

__all__ = [
    # 4.2 inertia
    "PartShape", "RigidPart", "PartInertia", "CompositeInertia", "MotorForkInertia",
    "parallelepiped_inertia", "triangular_prism_inertia", "cylinder_inertia", "sphere_inertia", "steiner",
    "half_cylinder_volume", "part_inertia", "composite_inertia", "fork_inertia", "payload_inertia",
    "total_inertia_with_offsets",
    "ALUMINIUM_DENSITY", "J_HUB", "FORK_CAVITY_R1", "FORK_CAVITY_R2", "FORK_GROOVE",
    "FORK_PART_EDGES", "FORK_PART_COM", "FORK_PARTS", "PAYLOAD_PART_EDGES", "PAYLOAD_PART_COM", "PAYLOAD_PARTS",
    # 4.3 Young's modulus
    "CantileverTestResult", "youngs_modulus_cantilever", "CANTILEVER_APPLIED_MASS", "CANTILEVER_DISPLACEMENT",
    "CANTILEVER_PLATE_MASS", "STANDARD_GRAVITY",
    # 2.3.1 / 4.4 calibration
    "LinearFit", "fit_linear",
    # 4.5 damping
    "LogDecrementResult", "log_decrement", "damping_from_decrement",
    # 4.4 swept sine
    "ChirpSignal", "linear_chirp", "FrequencyResponse", "h1_frequency_response", "ResonancePeaks",
    "find_resonances", "SweptSineResult", "identify_resonances",
    # 4.6 friction
    "DecaySimulator", "FreeDecayExperiment", "equivalent_damping", "CoulombFrictionResult",
    "identify_coulomb_friction",
]

FloatArray = NDArray[np.float64]


# ============================================================================
# helpers
# ============================================================================

def _vector(name: str, value: ArrayLike, *, min_size: int = 1, positive: bool = False,
            nonnegative: bool = False) -> FloatArray:
    """A finite 1-D float array of at least ``min_size`` entries (read-only copy)."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValidationError(name, f"expected a 1-D array of real numbers, got {type(value).__name__}") from exc
    if arr.ndim != 1:
        raise ValidationError(name, f"expected a 1-D array, got shape {arr.shape}")
    if arr.size < min_size:
        raise ValidationError(name, f"expected at least {min_size} samples, got {arr.size}")
    if not np.all(np.isfinite(arr)):
        raise ValidationError(name, "all entries must be finite (found NaN or inf)")
    if positive and not np.all(arr > 0):
        raise ValidationError(name, f"all entries must be > 0, got min {arr.min()}")
    if nonnegative and not np.all(arr >= 0):
        raise ValidationError(name, f"all entries must be >= 0, got min {arr.min()}")
    arr.setflags(write=False)
    return arr


def _same_length(name: str, arr: FloatArray, ref_name: str, ref: FloatArray) -> None:
    if arr.size != ref.size:
        raise ValidationError(name, f"expected {ref.size} entries (the length of {ref_name}), got {arr.size}")


def _uniform_time(name: str, t: FloatArray) -> float:
    """Sample time of a strictly increasing, uniformly sampled time vector [s]."""
    dt = np.diff(t)
    if not np.all(dt > 0):
        raise ValidationError(name, "must be strictly increasing")
    h = float(np.median(dt))
    if np.max(np.abs(dt - h)) > 1e-6 * max(h, 1e-12) + 1e-9 * max(1.0, float(np.max(np.abs(t)))):
        raise ValidationError(name, "must be uniformly sampled (constant step)")
    return h


# ============================================================================
# 4.2 Inertia terms from the part tables
# ============================================================================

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
        ax = tuple(axis)  # type: ignore[arg-type]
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


# ============================================================================
# 2.3.1 / 4.4 Linear calibration by least squares
# ============================================================================

@dataclass(frozen=True)
class LinearFit:
    """Least-squares line ``y = gain * x + offset``.

    Attributes
    ----------
    gain, offset : float
        theta1 [y-unit / x-unit] and theta2 [y-unit]; ``offset`` is 0 when
        fitted without intercept.
    gain_se, offset_se : float
        Standard errors from ``s^2 (X'X)^-1`` (``offset_se`` is 0 without intercept).
    residual_std : float
        ``s = sqrt(SS_res / (n - p))`` [y-unit], p = number of fitted parameters.
    r_squared : float
        ``1 - SS_res / SS_tot`` with the *centred* total sum of squares (also
        for the zero-intercept fit, so it can be negative there).
    n_samples : int
        Number of pairs.
    fit_intercept : bool
        Whether ``offset`` was fitted.
    """

    gain: float
    offset: float
    gain_se: float
    offset_se: float
    residual_std: float
    r_squared: float
    n_samples: int
    fit_intercept: bool

    def predict(self, x: ArrayLike) -> FloatArray:
        """``gain * x + offset``."""
        return self.gain * np.asarray(x, dtype=float) + self.offset


def fit_linear(x: ArrayLike, y: ArrayLike, *, fit_intercept: bool = True) -> LinearFit:
    """Fit ``y = theta1 x + theta2`` by linear least squares (:func:`numpy.linalg.lstsq`).

    The calibrations of the thesis: the potentiometer look-up table (2.3.1,
    ``theta[deg] = 68.1027 V - 109.0188``: x = voltage [V], y = angle [deg])
    and the strain gauge against the laser (4.4, ``w[mm] = 7.506 V``, fitted
    with ``fit_intercept=False`` since theta2 = 0).

    Parameters
    ----------
    x, y : (n,) arrays
        Regressor and response (any consistent units).
    fit_intercept : bool
        Fit theta2 (default) or force it to 0.

    Returns
    -------
    LinearFit
    """
    xv = _vector("x", x, min_size=1)
    yv = _vector("y", y, min_size=1)
    _same_length("y", yv, "x", xv)
    p = 2 if fit_intercept else 1
    n = xv.size
    if n <= p:
        raise ValidationError("x", f"expected more than {p} samples to fit {p} parameter(s) with an error estimate, got {n}")
    X = np.column_stack([xv, np.ones(n)]) if fit_intercept else xv[:, None]
    if np.ptp(xv) == 0 and (fit_intercept or not np.any(xv)):
        raise ValidationError("x", "all regressor values are equal: the slope is not identifiable")
    theta, _, rank, _ = np.linalg.lstsq(X, yv, rcond=None)
    if rank < p:
        raise ValidationError("x", "the regressor matrix is rank deficient")
    res = yv - X @ theta
    ss_res = float(res @ res)
    s2 = ss_res / (n - p)
    cov = s2 * np.linalg.inv(X.T @ X)
    ss_tot = float(np.sum((yv - yv.mean()) ** 2))
    r2 = 1.0 - ss_res / ss_tot if ss_tot > 0 else (1.0 if ss_res == 0 else 0.0)
    gain = float(theta[0])
    offset = float(theta[1]) if fit_intercept else 0.0
    return LinearFit(gain, offset, float(math.sqrt(cov[0, 0])),
                     float(math.sqrt(cov[1, 1])) if fit_intercept else 0.0,
                     float(math.sqrt(s2)), float(r2), n, bool(fit_intercept))


# ============================================================================
# 4.3 Young's modulus from the cantilever (beam) test
# ============================================================================

STANDARD_GRAVITY: float = 9.80665
"""g [m/s^2]. (The thesis's Table 4.10 implies g l^3 / I about 0.12 % lower; see the tests.)"""

CANTILEVER_APPLIED_MASS: FloatArray = np.array([0.005, 0.010, 0.015, 0.020, 0.025])
"""Table 4.10: masses m1 hung at the free end [kg]."""
CANTILEVER_APPLIED_MASS.setflags(write=False)
CANTILEVER_DISPLACEMENT: FloatArray = np.array([0.023, 0.029, 0.034, 0.039, 0.044])
"""Table 4.10: tip displacements Delta [m]."""
CANTILEVER_DISPLACEMENT.setflags(write=False)
CANTILEVER_PLATE_MASS: float = 0.019
"""m2: the thin reinforcing plate at the tip, always loaded [kg] (4.3)."""


@dataclass(frozen=True)
class CantileverTestResult:
    """Result of :func:`youngs_modulus_cantilever`.

    Attributes
    ----------
    force : (n,) array
        ``F = (m1 + m2) g`` [N].
    displacement : (n,) array
        Delta [m].
    E : (n,) array
        Per-row ``E = F l^3 / (3 I Delta)`` [Pa] (Table 4.10's column).
    E_mean : float
        Mean of the per-row values [Pa].
    stiffness : LinearFit
        Least-squares line ``F = k Delta (+ F0)``: ``gain`` = k [N/m].
    E_ls : float
        ``k l^3 / (3 I)`` [Pa] from the fitted slope.
    E_ls_se : float
        Its standard error [Pa] (from ``stiffness.gain_se``).
    """

    force: FloatArray
    displacement: FloatArray
    E: FloatArray
    E_mean: float
    stiffness: LinearFit
    E_ls: float
    E_ls_se: float


def youngs_modulus_cantilever(applied_mass: ArrayLike, displacement: ArrayLike, *, length: float = 0.387,
                              I: float = 2.954e-11, extra_mass: float = CANTILEVER_PLATE_MASS,
                              g: float = STANDARD_GRAVITY, fit_intercept: bool = True) -> CantileverTestResult:
    """Young's modulus from the tip-load test of a cantilever (4.3, Table 4.10).

    Per row ``E = F l^3 / (3 I Delta)`` with ``F = (m1 + m2) g``; the least
    squares estimate uses the slope ``k = dF/dDelta`` of all rows,
    ``E = k l^3 / (3 I)`` (with an intercept by default, which absorbs a zero
    offset of the displacement reading; ``fit_intercept=False`` forces the line
    through the origin).

    Parameters
    ----------
    applied_mass : (n,) array
        Masses m1 [kg], > 0.
    displacement : (n,) array
        Tip displacements Delta [m], > 0.
    length : float
        Free length l [m] (L = 0.387, Table 4.1).
    I : float
        Second moment of area [m^4] (2.954e-11, Table 4.1).
    extra_mass : float
        m2, mass always present at the tip [kg] (the plate, 0.019).
    g : float
        Gravity [m/s^2].
    fit_intercept : bool
        Passed to :func:`fit_linear` for the slope.
    """
    m1 = _vector("applied_mass", applied_mass, min_size=1, positive=True)
    delta = _vector("displacement", displacement, min_size=1, positive=True)
    _same_length("displacement", delta, "applied_mass", m1)
    l = real_scalar("length", length, positive=True)
    I = real_scalar("I", I, positive=True)
    m2 = real_scalar("extra_mass", extra_mass, nonnegative=True)
    g = real_scalar("g", g, positive=True)
    need = 3 if fit_intercept else 2
    if m1.size < need:
        raise ValidationError("applied_mass", f"expected at least {need} load cases for the least-squares slope, got {m1.size}")
    F = (m1 + m2) * g
    factor = l**3 / (3.0 * I)
    E = factor * F / delta
    fit = fit_linear(delta, F, fit_intercept=fit_intercept)
    if fit.gain <= 0:
        raise ValidationError("displacement", "the force-displacement slope is not positive")
    for arr in (F, E):
        arr.setflags(write=False)
    return CantileverTestResult(F, delta, E, float(E.mean()), fit, factor * fit.gain, factor * fit.gain_se)


# ============================================================================
# 4.5 Damping by the logarithmic decrement
# ============================================================================

def damping_from_decrement(eta: float) -> float:
    """Exact damping ratio from the logarithmic decrement: ``xi = eta / sqrt(4 pi^2 + eta^2)``.

    Inverse of ``eta = 2 pi xi / sqrt(1 - xi^2)`` ((4.7) evaluated over one
    damped period); the thesis's (4.8) approximates it by ``eta / (2 pi)``.
    """
    e = real_scalar("eta", eta)
    return e / math.sqrt(4.0 * math.pi**2 + e * e)


@dataclass(frozen=True)
class LogDecrementResult:
    """Result of :func:`log_decrement`.

    Attributes
    ----------
    xi : float
        Damping ratio from the mean decrement, exact relation ``eta / sqrt(4 pi^2 + eta^2)``.
    xi_approx : float
        The thesis's (4.8): ``eta / (2 pi)``.
    eta : float
        Mean logarithmic decrement over the used pairs.
    etas : (k,) array
        ``ln(y_i / y_{i+1})`` per pair of consecutive peaks one period apart (4.7)
        (positive peaks first, then negative ones if used).
    peak_times, peak_values : (p,) arrays
        Times [s] and (detrended) values of the accepted positive peaks
        (parabolically refined when ``refine``).
    trough_times, trough_values : (q,) arrays
        The same for the negative peaks (empty unless ``use_negative``); values are negative.
    period : float
        Damped period T_d [s] from the mean spacing of the used pairs.
    damped_frequency : float
        ``w_d = 2 pi / T_d`` [rad/s].
    damped_frequency_hz : float
        ``1 / T_d`` [Hz].
    natural_frequency : float
        ``w_0 = w_d / sqrt(1 - xi^2)`` [rad/s].
    noise_std : float
        Noise standard deviation used for the thresholds [signal unit].
    offset : float
        Value subtracted from the signal before the peak search [signal unit].
    """

    xi: float
    xi_approx: float
    eta: float
    etas: FloatArray
    peak_times: FloatArray
    peak_values: FloatArray
    trough_times: FloatArray
    trough_values: FloatArray
    period: float
    damped_frequency: float
    damped_frequency_hz: float
    natural_frequency: float
    noise_std: float
    offset: float


def _robust_noise_std(y: FloatArray) -> float:
    """White-noise std from the median absolute second difference: ``MAD(diff2) / 0.6745 / sqrt(6)``.

    The second difference of a smooth, densely sampled signal is tiny, so it
    is dominated by the noise (variance 6 sigma^2).
    """
    if y.size < 5:
        return 0.0
    d2 = np.diff(y, 2)
    return float(np.median(np.abs(d2 - np.median(d2))) / 0.6744897501960817 / math.sqrt(6.0))


def _dominant_period(y: FloatArray, dt: float) -> float:
    """Period [s] of the largest spectral peak (Hann window, 8x zero padding)."""
    n = y.size
    nfft = int(2 ** math.ceil(math.log2(8 * n)))
    spec = np.abs(np.fft.rfft(y * np.hanning(n), nfft))
    f = np.fft.rfftfreq(nfft, dt)
    spec[f < 2.0 / (n * dt)] = 0.0      # below two cycles per record: not an oscillation
    k = int(np.argmax(spec))
    if spec[k] <= 0 or f[k] <= 0:
        raise ValidationError("y", "no oscillation found in the signal")
    return 1.0 / float(f[k])


def _refine_extrema(t: FloatArray, y: FloatArray, idx: NDArray[np.intp], half_width: int) -> tuple[FloatArray, FloatArray]:
    """Vertex of a least-squares parabola through ``+-half_width`` samples around each maximum."""
    times = np.empty(idx.size)
    values = np.empty(idx.size)
    for j, k in enumerate(idx):
        lo, hi = max(0, k - half_width), min(y.size, k + half_width + 1)
        if hi - lo < 3:
            times[j], values[j] = t[k], y[k]
            continue
        tau = t[lo:hi] - t[k]
        c2, c1, c0 = np.polyfit(tau, y[lo:hi], 2)
        if c2 < 0:
            tv = -c1 / (2.0 * c2)
            if abs(tv) <= tau[-1] - tau[0]:
                times[j], values[j] = t[k] + tv, c0 - c1 * c1 / (4.0 * c2)
                continue
        times[j], values[j] = t[k], y[k]
    return times, values


def _extrema(t: FloatArray, y: FloatArray, dt: float, period: float, min_height: float, prominence: float,
             refine: bool, refine_fraction: float, max_peaks: int | None) -> tuple[FloatArray, FloatArray]:
    distance = max(1, int(round(0.6 * period / dt)))
    idx, _ = scipy.signal.find_peaks(y, height=min_height, prominence=prominence, distance=distance)
    if max_peaks is not None:
        idx = idx[:max_peaks]
    if refine:
        return _refine_extrema(t, y, idx, max(1, int(round(refine_fraction * period / dt))))
    return t[idx].astype(float), y[idx].astype(float)


def _pairs(times: FloatArray, values: FloatArray, period: float, tol: float) -> tuple[FloatArray, FloatArray]:
    """Decrements and spacings of consecutive peaks whose spacing is within ``tol`` of ``period``."""
    if times.size < 2:
        return np.zeros(0), np.zeros(0)
    sp = np.diff(times)
    ok = (np.abs(sp - period) <= tol * period) & (values[:-1] > 0) & (values[1:] > 0)
    etas = np.log(values[:-1][ok] / values[1:][ok])
    return etas, sp[ok]


def log_decrement(t: ArrayLike, y: ArrayLike, *, detrend: bool = True, use_negative: bool = False,
                  period: float | None = None, noise_std: float | None = None, min_snr: float = 10.0,
                  min_amplitude: float | None = None, max_peaks: int | None = None, refine: bool = True,
                  refine_fraction: float = 0.125, period_tolerance: float = 0.25) -> LogDecrementResult:
    """Damping ratio of a free decay by the logarithmic decrement (4.5, (4.7)-(4.8)).

    For ``x = X e^{-xi w0 t} cos(w_d t + phi)`` the ratio of two peaks one
    damped period ``T = 2 pi / w_d`` apart is ``e^{xi w0 T}``, so
    ``eta = ln(x_i / x_{i+1}) = 2 pi xi / sqrt(1 - xi^2)`` (4.7), whatever the
    pair; the thesis averages eta over the pairs and uses ``xi ~ eta / (2 pi)``
    (4.8). Here ``xi = eta / sqrt(4 pi^2 + eta^2)`` (exact) and the
    approximation is reported as ``xi_approx``.

    Peak search (:func:`scipy.signal.find_peaks`) on the signal minus its mean
    (``detrend``; the mean of a finite decay is not exactly its centre line:
    for the 15 s, 1.2 Hz, xi = 0.034 test signal it biases xi by +0.3 %, so
    pass ``detrend=False`` for a signal known to be centred): minimum spacing ``0.6 T``; height at least ``min_amplitude``
    (default ``min_snr`` times the noise std, so the last, noise-dominated peaks
    are left out); prominence at least 4 noise stds. Each peak is then refined
    by the vertex of a least-squares parabola over ``+-refine_fraction T``
    (which averages the noise instead of picking its maximum, an upward bias).
    Only pairs of *consecutive* accepted peaks whose spacing is within
    ``period_tolerance`` of ``T`` are used (a missed peak breaks a pair, it
    does not create a two-period decrement). Since consecutive decrements
    telescope, the mean is ``ln(x_first / x_last) / pairs`` over each unbroken
    run.

    Parameters
    ----------
    t : (n,) array
        Uniformly sampled, strictly increasing times [s].
    y : (n,) array
        Free-decay signal (any unit; the decrement is unit-free).
    detrend : bool
        Subtract the mean of ``y`` first.
    use_negative : bool
        Also use the negative peaks (of ``-y``); their decrements are appended.
    period : float or None
        Expected damped period T [s]; ``None`` estimates it from the largest
        spectral peak of the signal. It sets the peak spacing, the refinement
        window and the pair test; the reported period is measured from the peaks.
    noise_std : float or None
        Noise standard deviation [signal unit]; ``None`` estimates it robustly
        from the median absolute second difference.
    min_snr : float
        Height threshold in noise stds when ``min_amplitude`` is ``None``.
    min_amplitude : float or None
        Explicit minimum peak height (after detrending) [signal unit].
    max_peaks : int or None
        Use only the first ``max_peaks`` accepted peaks (of each sign); a
        window on the start of the decay.
    refine : bool
        Parabolic refinement of peak times and values.
    refine_fraction : float
        Half-width of the refinement window as a fraction of T (0 < . <= 0.25).
    period_tolerance : float
        Relative tolerance on the spacing of a pair (0 < . < 0.5).

    Returns
    -------
    LogDecrementResult

    Raises
    ------
    ValidationError
        Bad arguments (named), or fewer than two peaks one period apart (``y``).
    """
    tv = _vector("t", t, min_size=8)
    yv = _vector("y", y, min_size=8)
    _same_length("y", yv, "t", tv)
    dt = _uniform_time("t", tv)
    real_scalar("min_snr", min_snr, nonnegative=True)
    rf = real_scalar("refine_fraction", refine_fraction, positive=True, high=0.25)
    tol = real_scalar("period_tolerance", period_tolerance, positive=True, high=0.5, high_inclusive=False)
    if max_peaks is not None:
        max_peaks = positive_int("max_peaks", max_peaks, minimum=2)
    offset = float(yv.mean()) if detrend else 0.0
    y0 = yv - offset
    sigma = _robust_noise_std(y0) if noise_std is None else real_scalar("noise_std", noise_std, nonnegative=True)
    T = _dominant_period(y0, dt) if period is None else real_scalar("period", period, positive=True)
    if T < 4 * dt:
        raise ValidationError("period", f"a period of {T:g} s is under 4 samples (dt = {dt:g} s)")
    hmin = min_snr * sigma if min_amplitude is None else real_scalar("min_amplitude", min_amplitude, nonnegative=True)
    prom = 4.0 * sigma
    pt, pv = _extrema(tv, y0, dt, T, hmin, prom, refine, rf, max_peaks)
    etas, spacing = _pairs(pt, pv, T, tol)
    if use_negative:
        qt, qv = _extrema(tv, -y0, dt, T, hmin, prom, refine, rf, max_peaks)
        e2, s2 = _pairs(qt, qv, T, tol)
        etas, spacing = np.concatenate([etas, e2]), np.concatenate([spacing, s2])
        qv = -qv
    else:
        qt = qv = np.zeros(0)
    if etas.size == 0:
        raise ValidationError("y", f"need at least two peaks one period (T = {T:.4g} s) apart above {hmin:.3g}; "
                                   f"found {pt.size} peak(s)")
    eta = float(etas.mean())
    xi = damping_from_decrement(eta)
    Td = float(spacing.mean())
    wd = 2.0 * math.pi / Td
    w0 = wd / math.sqrt(1.0 - xi * xi)
    for arr in (etas, pt, pv, qt, qv):
        arr.setflags(write=False)
    return LogDecrementResult(xi, eta / (2.0 * math.pi), eta, etas, pt, pv, qt, qv, Td, wd, 1.0 / Td, w0, sigma, offset)


# ============================================================================
# 4.4 Natural frequencies from a swept-sine response
# ============================================================================

@dataclass(frozen=True)
class ChirpSignal:
    """A linear swept sine (Section 4.4: 1 -> 50 Hz in 30 s).

    Attributes
    ----------
    t : (n,) array
        Sample times ``k dt`` [s].
    u : (n,) array
        ``amplitude * cos(2 pi (f0 t + (f1 - f0) t^2 / (2 duration)))`` [input unit, e.g. N m].
    f0, f1 : float
        Start and end frequency [Hz].
    amplitude : float
        Amplitude [input unit].
    """

    t: FloatArray
    u: FloatArray
    f0: float
    f1: float
    amplitude: float


def linear_chirp(duration: float = 30.0, dt: float = 1e-3, f0: float = 1.0, f1: float = 50.0,
                 amplitude: float = 0.02) -> ChirpSignal:
    """A linear chirp (:func:`scipy.signal.chirp`, ``method="linear"``) sampled every ``dt``.

    Parameters
    ----------
    duration : float
        Sweep time [s] (30 in 4.4).
    dt : float
        Sample time [s]; ``f1`` must be below the Nyquist frequency ``1/(2 dt)``.
    f0, f1 : float
        Start and end frequencies [Hz] (1 and 50 in 4.4).
    amplitude : float
        Amplitude (a torque in N m for the arm; small enough to stay linear).
    """
    T = real_scalar("duration", duration, positive=True)
    h = real_scalar("dt", dt, positive=True)
    f0 = real_scalar("f0", f0, positive=True)
    f1 = real_scalar("f1", f1, positive=True)
    A = real_scalar("amplitude", amplitude, positive=True)
    if f1 >= 0.5 / h:
        raise ValidationError("f1", f"must be below the Nyquist frequency {0.5 / h:g} Hz, got {f1}")
    n = int(round(T / h))
    if n < 2:
        raise ValidationError("duration", f"expected at least 2 samples, got duration/dt = {T / h:g}")
    t = h * np.arange(n)
    u = A * scipy.signal.chirp(t, f0=f0, t1=T, f1=f1, method="linear")
    t.setflags(write=False)
    u.setflags(write=False)
    return ChirpSignal(t, u, f0, f1, A)


@dataclass(frozen=True)
class FrequencyResponse:
    """Empirical frequency response from input/output records.

    Attributes
    ----------
    f_hz : (k,) array
        Frequency grid [Hz] (0 .. fs/2, step ``fs / nperseg``).
    H : (k,) complex array
        H1 estimate ``S_uy / S_uu`` [output unit / input unit].
    coherence : (k,) array
        Magnitude-squared coherence ``|S_uy|^2 / (S_uu S_yy)`` in [0, 1].
    fs : float
        Sampling frequency [Hz].
    nperseg : int
        Welch segment length [samples].
    """

    f_hz: FloatArray
    H: NDArray[np.complex128]
    coherence: FloatArray
    fs: float
    nperseg: int

    @property
    def magnitude(self) -> FloatArray:
        """``|H|`` [output unit / input unit]."""
        return np.abs(self.H)

    @property
    def magnitude_db(self) -> FloatArray:
        """``20 log10 |H|`` [dB]."""
        return 20.0 * np.log10(np.maximum(np.abs(self.H), np.finfo(float).tiny))

    @property
    def omega(self) -> FloatArray:
        """Frequency grid [rad/s]."""
        return 2.0 * math.pi * self.f_hz

    @property
    def resolution_hz(self) -> float:
        """Grid step ``fs / nperseg`` [Hz]."""
        return self.fs / self.nperseg


def h1_frequency_response(u: ArrayLike, y: ArrayLike, fs: float, *, resolution_hz: float = 0.1,
                          nperseg: int | None = None, overlap: float = 0.5, window: str = "hann") -> FrequencyResponse:
    """H1 estimate of the frequency response ``y/u`` by Welch averaging.

    ``H1(f) = S_uy(f) / S_uu(f)`` (cross spectrum :func:`scipy.signal.csd`
    over input auto-spectrum :func:`scipy.signal.welch`; with scipy's
    convention ``S_uy = E[conj(U) Y]``), unbiased by output noise; coherence
    ``|S_uy|^2 / (S_uu S_yy)``.

    Parameters
    ----------
    u, y : (n,) arrays
        Input (e.g. torque [N m]) and output (e.g. w_tip [m]) samples.
    fs : float
        Sampling frequency [Hz].
    resolution_hz : float
        Wanted frequency step [Hz]; ``nperseg = ceil(fs / resolution_hz)`` when
        ``nperseg`` is not given (0.1 Hz or finer resolves the first mode, half-power
        width ``2 xi f1 ~ 0.5 Hz``).
    nperseg : int or None
        Explicit segment length [samples]; must not exceed ``n``.
    overlap : float
        Segment overlap fraction in [0, 1).
    window : str
        Window name for :func:`scipy.signal.get_window`.
    """
    uv = _vector("u", u, min_size=8)
    yv = _vector("y", y, min_size=8)
    _same_length("y", yv, "u", uv)
    fs = real_scalar("fs", fs, positive=True)
    ov = real_scalar("overlap", overlap, low=0.0, high=1.0, high_inclusive=False)
    if nperseg is None:
        res = real_scalar("resolution_hz", resolution_hz, positive=True)
        nps = int(math.ceil(fs / res))
        if nps > uv.size:
            raise ValidationError("resolution_hz", f"{res:g} Hz needs segments of {nps} samples; the record has {uv.size}")
    else:
        nps = positive_int("nperseg", nperseg, minimum=8)
        if nps > uv.size:
            raise ValidationError("nperseg", f"must not exceed the record length {uv.size}, got {nps}")
    if not np.any(uv != uv[0]):
        raise ValidationError("u", "the input is constant: no excitation")
    nov = int(ov * nps)
    kw = dict(fs=fs, window=window, nperseg=nps, noverlap=nov, detrend="constant")
    f, Suu = scipy.signal.welch(uv, **kw)
    _, Syy = scipy.signal.welch(yv, **kw)
    _, Suy = scipy.signal.csd(uv, yv, **kw)
    tiny = np.finfo(float).tiny
    H = Suy / np.maximum(Suu, tiny)
    coh = np.abs(Suy) ** 2 / np.maximum(Suu * Syy, tiny)
    coh = np.clip(coh, 0.0, 1.0)
    for arr in (f, H, coh):
        arr.setflags(write=False)
    return FrequencyResponse(f, H, coh, fs, nps)


@dataclass(frozen=True)
class ResonancePeaks:
    """Resonance peaks picked on ``|H|`` (dB), sorted by frequency.

    Attributes
    ----------
    f_hz : (k,) array
        Peak frequencies after parabolic interpolation [Hz].
    omega : (k,) array
        The same in rad/s.
    magnitude : (k,) array
        Interpolated ``|H|`` at the peaks [output unit / input unit].
    magnitude_db : (k,) array
        The same in dB.
    prominence_db : (k,) array
        Prominence of each peak [dB] (:func:`scipy.signal.find_peaks`).
    coherence : (k,) array
        Coherence at the peak bins.
    index : (k,) int array
        Grid index of each peak bin.
    """

    f_hz: FloatArray
    omega: FloatArray
    magnitude: FloatArray
    magnitude_db: FloatArray
    prominence_db: FloatArray
    coherence: FloatArray
    index: NDArray[np.intp]

    @property
    def count(self) -> int:
        """Number of peaks."""
        return int(self.f_hz.size)


def find_resonances(response: FrequencyResponse, *, band: tuple[float, float] = (2.0, 45.0),
                    prominence_db: float = 6.0, min_coherence: float = 0.0) -> ResonancePeaks:
    """Resonance peaks of an estimated frequency response.

    :func:`scipy.signal.find_peaks` on ``20 log10 |H|`` restricted to
    ``band``, keeping peaks with at least ``prominence_db`` of prominence and
    coherence at least ``min_coherence``; each peak is refined by the vertex of
    the parabola through the peak bin and its two neighbours (in dB):
    ``p = (a - c) / (2 (a - 2b + c))``, ``f = f_k + p df``,
    ``|H|_dB = b - (a - c) p / 4``.

    Parameters
    ----------
    response : FrequencyResponse
        Output of :func:`h1_frequency_response`.
    band : (float, float)
        Search band [Hz]; for the arm's w_tip/torque the rigid mode is absent
        (w_tip only sees the flexural modes: the response is flat below the
        first resonance) but the chirp has no energy below f0, so start above it.
    prominence_db : float
        Minimum prominence [dB].
    min_coherence : float
        Minimum coherence at the peak bin, in [0, 1].
    """
    if not isinstance(response, FrequencyResponse):
        raise ValidationError("response", f"expected a FrequencyResponse, got {type(response).__name__}")
    try:
        lo, hi = (float(band[0]), float(band[1]))
    except (TypeError, ValueError, IndexError):
        raise ValidationError("band", f"expected (f_low, f_high) in Hz, got {band!r}") from None
    if not (0 <= lo < hi):
        raise ValidationError("band", f"expected 0 <= f_low < f_high, got {band!r}")
    prom = real_scalar("prominence_db", prominence_db, positive=True)
    cmin = real_scalar("min_coherence", min_coherence, low=0.0, high=1.0)
    f = response.f_hz
    sel = np.nonzero((f >= lo) & (f <= hi))[0]
    if sel.size < 3:
        raise ValidationError("band", f"fewer than 3 frequency bins in {band!r} Hz (step {response.resolution_hz:g} Hz)")
    mdb = response.magnitude_db
    local, props = scipy.signal.find_peaks(mdb[sel], prominence=prom)
    idx = sel[local]
    keep = (idx > 0) & (idx < f.size - 1) & (response.coherence[idx] >= cmin)
    idx, prominences = idx[keep], props["prominences"][keep]
    df = response.resolution_hz
    a, b, c = mdb[idx - 1], mdb[idx], mdb[idx + 1]
    den = a - 2.0 * b + c
    p = np.where(den < 0, 0.5 * (a - c) / np.where(den < 0, den, -1.0), 0.0)
    p = np.clip(p, -0.5, 0.5)
    fk = f[idx] + p * df
    peak_db = b - 0.25 * (a - c) * p
    out = (fk, 2.0 * math.pi * fk, 10.0 ** (peak_db / 20.0), peak_db, prominences.astype(float),
           response.coherence[idx].astype(float), idx.astype(np.intp))
    for arr in out:
        arr.setflags(write=False)
    return ResonancePeaks(*out)


@dataclass(frozen=True)
class SweptSineResult:
    """Result of :func:`identify_resonances`: the estimated response and its peaks."""

    response: FrequencyResponse
    peaks: ResonancePeaks


def identify_resonances(u: ArrayLike, y: ArrayLike, fs: float, *, band: tuple[float, float] = (2.0, 45.0),
                        resolution_hz: float = 0.1, prominence_db: float = 6.0, min_coherence: float = 0.0,
                        overlap: float = 0.5) -> SweptSineResult:
    """Natural frequencies from a swept-sine test (4.4, Figure 4.5).

    :func:`h1_frequency_response` of ``y`` (the strain-gauge w_tip [m]) to
    ``u`` (the torque [N m]) followed by :func:`find_resonances`; see those
    for the parameters. Peak frequencies are in ``result.peaks.f_hz`` [Hz] and
    ``result.peaks.omega`` [rad/s].
    """
    resp = h1_frequency_response(u, y, fs, resolution_hz=resolution_hz, overlap=overlap)
    return SweptSineResult(resp, find_resonances(resp, band=band, prominence_db=prominence_db, min_coherence=min_coherence))


# ============================================================================
# 4.6 Coulomb friction from the equivalent damping of a free hub oscillation
# ============================================================================

class DecaySimulator(Protocol):
    """Anything that simulates the free decay for a candidate Coulomb torque."""

    def deflection(self, tau_c: float) -> tuple[FloatArray, FloatArray]:
        """Times [s] and tip deflection w(L) [m] for Coulomb friction ``tau_c`` [N m]."""
        ...

    @property
    def period(self) -> float:
        """Expected oscillation period while the hub slips [s]."""
        ...


@dataclass(frozen=True)
class FreeDecayExperiment:
    """The friction experiment of 4.6, simulated: hub free, zero torque, initial tip deflection.

    The arm (:class:`~plants.flexible_arm.model.ArmModel`) starts at rest
    with its tip deflected by ``tip_deflection0`` (all of it in the first
    mode: ``delta_1 = w0 / phi_c1(L)``) and is released; Karnopp friction
    (``tau_s``, candidate ``tau_c``, ``d``) acts on the hub. Integrated by
    :func:`~plants.flexible_arm.dynamics.simulate_open_loop` (RK4, step ``dt``).

    Parameters
    ----------
    model : ArmModel
        Linear part of the plant.
    tau_s : float
        Static friction [N m] (identified first, 4.6: 0.065).
    d : float
        Karnopp dead zone [rad/s].
    tip_deflection0 : float
        Initial tip deflection w(L) [m] (nonzero).
    duration : float
        Simulated time [s].
    dt : float
        Step [s].
    saturation : TorqueSaturation or None
        Drive limit (irrelevant at zero torque; kept for completeness).
    substeps : int
        RK4 steps per sample (integration step ``dt / substeps``).
    """

    model: ArmModel
    tau_s: float
    d: float
    tip_deflection0: float = 0.05
    duration: float = 1.0
    dt: float = 1e-3
    saturation: TorqueSaturation | None = None
    substeps: int = 1

    def __post_init__(self) -> None:
        positive_int("substeps", self.substeps)
        if not isinstance(self.model, ArmModel):
            raise ValidationError("model", f"expected an ArmModel, got {type(self.model).__name__}")
        real_scalar("tau_s", self.tau_s, nonnegative=True)
        real_scalar("d", self.d, positive=True)
        w0 = real_scalar("tip_deflection0", self.tip_deflection0)
        if w0 == 0:
            raise ValidationError("tip_deflection0", "must be nonzero")
        T = real_scalar("duration", self.duration, positive=True)
        h = real_scalar("dt", self.dt, positive=True)
        if T < 2 * h:
            raise ValidationError("duration", f"must cover at least 2 steps of dt = {h}")

    @property
    def period(self) -> float:
        """First-mode period ``2 pi / w_1`` of the free (slipping) arm [s]."""
        return 2.0 * math.pi / float(self.model.omegas[0])

    def initial_state(self) -> FloatArray:
        """State at release: ``delta_1 = w0 / phi_c1(L)``, everything else 0."""
        x0 = np.zeros(self.model.continuous.n_states)
        x0[1] = self.tip_deflection0 / float(self.model.tip_gains[0])
        return x0

    def simulate(self, tau_c: float) -> OpenLoopTrajectory:
        """Free decay with Coulomb friction ``tau_c`` [N m] (``0 <= tau_c <= tau_s``)."""
        tc = real_scalar("tau_c", tau_c, nonnegative=True)
        dyn = ArmDynamics(self.model, KarnoppFriction(self.tau_s, tc, self.d), self.saturation)
        n = int(round(self.duration / self.dt))
        return simulate_open_loop(dyn, self.initial_state(), np.zeros(n), self.dt, substeps=self.substeps)

    def deflection(self, tau_c: float) -> tuple[FloatArray, FloatArray]:
        """Times [s] and true tip deflection w(L) [m] of :meth:`simulate`."""
        tr = self.simulate(tau_c)
        return tr.t, tr.y[:, 1]


def equivalent_damping(t: ArrayLike, w: ArrayLike, period: float, *, n_peaks: int = 3,
                       noise_std: float | None = None) -> LogDecrementResult:
    """Equivalent damping ratio varsigma of a free hub oscillation (4.6).

    The logarithmic decrement (:func:`log_decrement`) of the tip deflection
    over a fixed window: the first ``n_peaks`` positive peaks after release,
    spaced one free-arm period ``period`` apart (so ``n_peaks - 1`` decrements;
    default 3 peaks, two decrements), without detrending.

    Why this window: with Coulomb friction the 7.3 Hz oscillation of the
    slipping hub decays almost linearly and within a few periods the hub
    sticks (tau_s = 0.065 N m); afterwards the beam swings at the clamped
    frequency (~1.2 Hz) with almost no damping and an amplitude set by where
    the hub stopped. Only the slipping peaks carry the friction; peaks of the
    stuck phase are rejected by the spacing test (their spacing is ~6 T).
    With 50 mm of initial deflection at least three slipping peaks exist for
    tau_c up to about 0.012 N m, and the first two decrements grow strictly with
    tau_c.

    Parameters
    ----------
    t, w : (n,) arrays
        Times [s] and tip deflection [m] (uniform sampling).
    period : float
        Period of the slipping oscillation [s] (``2 pi / w_1``).
    n_peaks : int
        Number of leading peaks used (>= 2).
    noise_std : float or None
        Measurement noise std [m] for the peak thresholds (``None``: estimated).
    """
    n = positive_int("n_peaks", n_peaks, minimum=2)
    return log_decrement(t, w, detrend=False, period=period, max_peaks=n, noise_std=noise_std)


@dataclass(frozen=True)
class CoulombFrictionResult:
    """Result of :func:`identify_coulomb_friction`.

    Attributes
    ----------
    tau_c : float
        Estimate [N m]: the root of ``gamma(tau_c) = varsigma``.
    varsigma : float
        Equivalent damping ratio of the measured decay.
    measured : LogDecrementResult
        Its log-decrement analysis (peaks, decrements).
    tau_c_grid : (k,) array
        Candidate Coulomb torques simulated [N m].
    gamma : (k,) array
        Equivalent damping ratio of each simulation.
    increasing : bool
        True if gamma grows with tau_c (it must be strictly monotone).
    """

    tau_c: float
    varsigma: float
    measured: LogDecrementResult
    tau_c_grid: FloatArray
    gamma: FloatArray
    increasing: bool

    def gamma_at(self, tau_c: ArrayLike) -> FloatArray:
        """The PCHIP interpolant ``gamma(tau_c)`` used for the inversion."""
        return scipy.interpolate.PchipInterpolator(self.tau_c_grid, self.gamma)(np.asarray(tau_c, dtype=float))


def identify_coulomb_friction(t: ArrayLike, w: ArrayLike, simulator: DecaySimulator, tau_c_grid: ArrayLike, *,
                              n_peaks: int = 3, noise_std: float | None = None) -> CoulombFrictionResult:
    """Coulomb friction from the equivalent damping of a free hub oscillation (4.6).

    1. varsigma = :func:`equivalent_damping` of the measured deflection ``w``.
    2. For each candidate ``tau_c`` in ``tau_c_grid``, simulate the same
       experiment (``simulator.deflection``) and compute its equivalent damping
       ``gamma(tau_c)`` with the same window.
    3. Check that ``gamma`` is strictly monotone on the grid, interpolate it
       (:class:`scipy.interpolate.PchipInterpolator`, shape preserving so the
       interpolant stays monotone) and solve ``gamma(tau_c) = varsigma`` with
       :func:`scipy.optimize.brentq`.

    Parameters
    ----------
    t, w : (n,) arrays
        Measured times [s] and tip deflection [m] (e.g. the strain gauge).
    simulator : DecaySimulator
        E.g. :class:`FreeDecayExperiment`; its ``period`` sets the peak spacing.
    tau_c_grid : (k,) array
        Strictly increasing candidate Coulomb torques [N m], k >= 3, >= 0.
    n_peaks : int
        Peaks per decay analysis (see :func:`equivalent_damping`).
    noise_std : float or None
        Noise std [m] of the *measured* deflection (``None``: estimated); the
        simulations are noise-free and use their own (tiny) estimate.

    Raises
    ------
    ValidationError
        ``tau_c_grid`` not increasing / too short / gamma not monotone or a
        simulation without enough peaks; ``w`` when varsigma lies outside the
        range of gamma on the grid.
    """
    grid = _vector("tau_c_grid", tau_c_grid, min_size=3, nonnegative=True)
    if not np.all(np.diff(grid) > 0):
        raise ValidationError("tau_c_grid", "must be strictly increasing")
    for name in ("deflection", "period"):
        if not hasattr(simulator, name):
            raise ValidationError("simulator", f"expected an object with a {name!r} attribute (see DecaySimulator)")
    period = real_scalar("simulator.period", simulator.period, positive=True)
    measured = equivalent_damping(t, w, period, n_peaks=n_peaks, noise_std=noise_std)
    gam = np.empty(grid.size)
    for j, tc in enumerate(grid):
        ts, ws = simulator.deflection(float(tc))
        try:
            gam[j] = equivalent_damping(ts, ws, period, n_peaks=n_peaks).xi
        except ValidationError as exc:
            raise ValidationError("tau_c_grid", f"the simulation with tau_c = {tc:g} N m gives no usable decay ({exc}); "
                                                "narrow the grid or start from a larger deflection") from exc
    d = np.diff(gam)
    if np.all(d > 0):
        increasing = True
    elif np.all(d < 0):
        increasing = False
    else:
        raise ValidationError("tau_c_grid", f"gamma(tau_c) is not monotone on the grid: {np.round(gam, 5).tolist()}")
    vs = measured.xi
    if not (gam.min() <= vs <= gam.max()):
        raise ValidationError("w", f"the measured equivalent damping {vs:.5g} lies outside gamma on the grid "
                                   f"[{gam.min():.5g}, {gam.max():.5g}]; widen tau_c_grid")
    interp = scipy.interpolate.PchipInterpolator(grid, gam)
    if vs == gam[0]:
        est = float(grid[0])
    elif vs == gam[-1]:
        est = float(grid[-1])
    else:
        est = float(scipy.optimize.brentq(lambda x: float(interp(x)) - vs, float(grid[0]), float(grid[-1]), xtol=1e-12))
    gam.setflags(write=False)
    return CoulombFrictionResult(est, vs, measured, grid, gam, increasing)
