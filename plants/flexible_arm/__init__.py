"""The single-link flexible arm of Bossi (2009): parameters, modes, model, nonlinear elements,
sensors and identification procedures.

Typical use::

    from plants.flexible_arm import arm_model
    model = arm_model("default", n_modes=1)     # thesis control model
    sysd = model.discrete(0.03)                 # smpc.systems.LTISystem, exact ZOH
"""

from plants.flexible_arm.model import ArmModel, arm_model
from plants.flexible_arm.params import ArmParameters, get_parameters, load_parameters

__all__ = ["ArmModel", "ArmParameters", "arm_model", "get_parameters", "load_parameters"]
