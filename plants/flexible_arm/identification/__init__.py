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

Modules: :mod:`~plants.flexible_arm.identification.inertia`,
:mod:`~plants.flexible_arm.identification.calibration`,
:mod:`~plants.flexible_arm.identification.cantilever`,
:mod:`~plants.flexible_arm.identification.decrement`,
:mod:`~plants.flexible_arm.identification.swept_sine`,
:mod:`~plants.flexible_arm.identification.coulomb` (and ``checks``, the argument checks); every
public name is importable from here.
"""

from __future__ import annotations

from plants.flexible_arm.identification.calibration import LinearFit, fit_linear
from plants.flexible_arm.identification.cantilever import (
    CANTILEVER_APPLIED_MASS,
    CANTILEVER_DISPLACEMENT,
    CANTILEVER_PLATE_MASS,
    STANDARD_GRAVITY,
    CantileverTestResult,
    youngs_modulus_cantilever,
)
from plants.flexible_arm.identification.coulomb import (
    CoulombFrictionResult,
    DecaySimulator,
    FreeDecayExperiment,
    equivalent_damping,
    identify_coulomb_friction,
)
from plants.flexible_arm.identification.decrement import LogDecrementResult, damping_from_decrement, log_decrement
from plants.flexible_arm.identification.inertia import (
    ALUMINIUM_DENSITY,
    FORK_CAVITY_R1,
    FORK_CAVITY_R2,
    FORK_GROOVE,
    FORK_PART_COM,
    FORK_PART_EDGES,
    FORK_PARTS,
    J_HUB,
    PAYLOAD_PART_COM,
    PAYLOAD_PART_EDGES,
    PAYLOAD_PARTS,
    CompositeInertia,
    MotorForkInertia,
    PartInertia,
    PartShape,
    RigidPart,
    composite_inertia,
    cylinder_inertia,
    fork_inertia,
    half_cylinder_volume,
    parallelepiped_inertia,
    part_inertia,
    payload_inertia,
    sphere_inertia,
    steiner,
    total_inertia_with_offsets,
    triangular_prism_inertia,
)
from plants.flexible_arm.identification.swept_sine import (
    ChirpSignal,
    FrequencyResponse,
    ResonancePeaks,
    SweptSineResult,
    find_resonances,
    h1_frequency_response,
    identify_resonances,
    linear_chirp,
)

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
