"""The linear example of ampyc's stochastic MPC notebook (a simplified segway), built on smpc's model types.

Typical use::

    from plants.ampyc_linear import NOTEBOOK, segway_system, segway_constraints, segway_weights
    sysd = segway_system()                      # smpc.systems.LTISystem, F = I (2 disturbances, 1 input)
    cons = segway_constraints(probability=0.1)  # six one-sided ChanceConstraints
"""

from plants.ampyc_linear.model import NOTEBOOK, SegwayParameters, segway_constraints, segway_system, segway_weights

__all__ = ["NOTEBOOK", "SegwayParameters", "segway_constraints", "segway_system", "segway_weights"]
