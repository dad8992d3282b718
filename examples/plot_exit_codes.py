"""
Exit codes of Algorithm 1
=========================

Algorithm 1 (thesis 6.4, Table 6.1) relaxes Problem P4 step by step until it is feasible:
0 the full problem, 1 without the terminal region, 2 with relaxed probabilities
(``p <- min(1, mu p)``), 3 mean-only constraints, 4 without state constraints, 5 without
constraints on ``u(t+i), i > 0``, 6 without the constraint on ``u(t)``. A start far from the
origin forces relaxations, the more so the more aggressive the tuning and the larger the
noise. Histograms over a few noise realisations for a mild and an aggressive design.
"""
import os
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import smpc

small = os.environ.get("SMPC_EXAMPLE_SIZE") == "small"
out = Path(os.environ.get("SMPC_EXAMPLE_OUT", "outputs/examples"))
(runs, K), Ts = ((1, 25) if small else (4, 50)), 0.1
plant_model = smpc.LTISystem(A=[[0, 1], [0, 0]], B=[[0], [1]], F=[[0], [1]])
model = plant_model.discretize(Ts)

fig, ax = plt.subplots(figsize=(6, 3.5))
box = smpc.ChanceConstraint.box
cons = [*box(1, -0.6, 0.6, 0.2, size=2, name="velocity"), *box(0, -0.5, 0.5, 0.2, size=1, on="input", name="force")]
for j, (label, q, W) in enumerate((("mild: Q = I, W = 1e-3", 1.0, 1e-3), ("aggressive: Q = diag(10, 1), W = 4e-3", 10.0, 4e-3))):
    ctrl = smpc.StochasticMPC(model, [[W]], np.diag([q, 1.0]), [[1.0]], cons, smpc.SMPCConfig(N=10))
    codes = []
    for r in range(runs):
        w = np.random.default_rng(r).normal(0.0, np.sqrt(W), size=(K, 1))
        res = smpc.simulate(smpc.LinearPlant(plant_model), ctrl, duration=K * Ts, x0=[-1.5, 0.0],
                            feedback="true_state", disturbance=w)
        codes.extend(res.exit_code.tolist())
    counts = np.bincount(codes, minlength=7)
    print(f"{label}: exit code counts {counts.tolist()}")
    ax.bar(np.arange(7) + (j - 0.5) * 0.4, counts / counts.sum(), width=0.4, label=label)
short = ("feasible", "no terminal", "p relaxed", "mean only", "no state", "u(t+i) free", "u(t) free")
ax.set_xticks(range(7), [f"{c.value}\n{short[c.value]}" for c in smpc.ExitCode], fontsize=7)
ax.set(ylabel="fraction of steps", title=f"Algorithm 1 exit codes, {runs} x {K} steps")
ax.legend()
fig.tight_layout()
out.mkdir(parents=True, exist_ok=True)
fig.savefig(out / "exit_codes.png", dpi=80)
