"""
SMPC on your own 2-state system
===============================

A double integrator (position, velocity) driven by a force with additive noise on the
force, regulated to the origin by the chance-constrained MPC of chapter 6 (Problem P4
through Algorithm 1), using only the public API of :mod:`smpc`. Each constraint may be
violated with probability at most 0.2 at every predicted step (thesis (6.2)); Cantelli's
inequality turns that into a deterministic margin (6.14)/(6.15).

Set ``SMPC_EXAMPLE_SIZE=small`` for a short run (the test suite does).
"""
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import smpc

small = os.environ.get("SMPC_EXAMPLE_SIZE") == "small"
out = Path(os.environ.get("SMPC_EXAMPLE_OUT", "outputs/examples"))
Ts, W = 0.1, 1e-3                                    # sample time [s], noise variance [N^2]
plant_model = smpc.LTISystem(A=[[0, 1], [0, 0]], B=[[0], [1]], F=[[0], [1]])   # continuous
model = plant_model.discretize(Ts)                   # exact ZOH, F w held over the sample

box = smpc.ChanceConstraint.box
constraints = [*box(0, -3.0, 0.2, 0.2, size=2, name="position"),
               *box(1, -0.6, 0.6, 0.2, size=2, name="velocity"),
               *box(0, -0.5, 0.5, 0.2, size=1, on="input", name="force")]
ctrl = smpc.StochasticMPC(model, W=[[W]], Q=np.diag([1.0, 1.0]), R=[[10.0]],
                          constraints=constraints, config=smpc.SMPCConfig(N=15))

K = 30 if small else 60
w = np.random.default_rng(1).normal(0.0, np.sqrt(W), size=(K, 1))
res = smpc.simulate(smpc.LinearPlant(plant_model), ctrl, duration=K * Ts, x0=[-1.5, 0.0],
                    feedback="true_state", disturbance=w)
print("exit codes of Algorithm 1:", np.bincount(res.exit_code, minlength=7).tolist())
print("largest velocity: %.3f (bound 0.6)" % res.y_true[:, 1].max())

fig, ax = plt.subplots(3, 1, sharex=True, figsize=(6, 6))
for i, (label, lim) in enumerate((("position", 0.2), ("velocity", 0.6))):
    ax[i].plot(res.t, res.y_true[:, i], ".-")
    ax[i].axhline(lim, color="r", ls="--", lw=1)
    ax[i].set_ylabel(label)
ax[2].step(res.t, res.u[:, 0], where="post")
ax[2].axhline(0.5, color="r", ls="--", lw=1)
ax[2].set(ylabel="force", xlabel="t [s]")
fig.suptitle("StochasticMPC on a double integrator (p = 0.2 per constraint)")
out.mkdir(parents=True, exist_ok=True)
fig.savefig(out / "own_system.png", dpi=80)
