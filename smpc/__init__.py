"""smpc: generic chance-constrained (stochastic) linear model predictive control.

This package knows nothing about any particular plant. It holds the linear
model type (:class:`smpc.systems.LTISystem`), validation helpers and, as the
project grows, the controllers, sets, Monte Carlo engine and gap diagnosis
(see ``ARCHITECTURE.md``).
"""

from smpc.errors import SMPCError, ValidationError
from smpc.systems import LTISystem, IntegralAugmentation, augment_integral, zoh_discretize

__all__ = [
    "SMPCError",
    "ValidationError",
    "LTISystem",
    "IntegralAugmentation",
    "augment_integral",
    "zoh_discretize",
]

__version__ = "0.1.0"
