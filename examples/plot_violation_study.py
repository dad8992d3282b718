"""
A violation study with Clopper-Pearson intervals
================================================

A Monte Carlo study declared in TOML (the format of ``smpc mc run``; see the how-to) on the
generic plant kind ``lti``: a double integrator under an LQR that ignores the constraint, a
nominal MPC that treats it as hard, and the offline-tightened SMPC (Cantelli (6.14) on the
offline covariance (6.7)), all on the same noise realisations. Per controller and step: the
empirical probability that the velocity leaves its bound, with its exact 95 % Clopper-Pearson
interval, against the design probability p = 0.2.
"""
import os
import tempfile
import tomllib
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np

import smpc

runs = 40 if os.environ.get("SMPC_EXAMPLE_SIZE") == "small" else 400
out = Path(os.environ.get("SMPC_EXAMPLE_OUT", "outputs/examples"))
weights = "Q = [1, 1], R = [1], u_min = [-1], u_max = [1]"
design = "Q = [1, 1], R = [1], N = 10, W = [1e-3]"                   # the tightened SMPC's design
study = smpc.study_from_dict(tomllib.loads(f"""
name = "double_integrator"
runs = {runs}
seed = 7
Ts = 0.1
duration = 4.0
plant = {{ kind = "lti", continuous = true, A = [[0, 1], [0, 0]], B = [[0], [1]], F = [[0], [1]] }}
initial_state = {{ kind = "gaussian", mean = [-1.5, 0.0], std = [0.05, 0.0] }}
process_noise = {{ kind = "gaussian", variance = [1e-3] }}
estimator = {{ kind = "true_state" }}
constraints = [{{ name = "velocity", signal = "state", index = 1, lower = -0.6, upper = 0.6, p = 0.2 }},
  {{ name = "force", signal = "input", index = 0, lower = -1, upper = 1, p = 1.0 }}]
controllers = [{{ name = "lqr", kind = "lqr", params = {{ {weights} }} }},
  {{ name = "nominal_mpc", kind = "mpc", params = {{ {weights}, N = 10, constraints_from_study = true }} }},
  {{ name = "smpc_qp", kind = "experiments.chapter6:smpc_qp_controller", params = {{ {design} }} }}]
"""))
with tempfile.TemporaryDirectory() as tmp:
    summary = smpc.run_study(study, tmp, runner="serial", progress=False).summary

fig, ax = plt.subplots(figsize=(6, 3.5))
for i, name in enumerate(summary["controllers"]):
    rows = [e for e in summary["violation_per_step"] if e["controller"] == name and e["constraint"] == "velocity"]
    t = np.array([e["step"] for e in rows]) * summary["Ts"]
    ax.plot(t, [e["p_hat"] for e in rows], color=f"C{i}", label=name)
    ax.fill_between(t, [e["ci_low"] for e in rows], [e["ci_high"] for e in rows], color=f"C{i}", alpha=0.3)
ax.axhline(0.2, color="k", ls="--", lw=1, label="design p")
ax.set(xlabel="t [s]", ylabel="P(|velocity| > 0.6)", title=f"{runs} runs, 95 % Clopper-Pearson")
ax.legend()
fig.tight_layout()
print({(v["controller"], v["constraint"]): round(v["p_hat"], 3) for v in summary["violation"]})
out.mkdir(parents=True, exist_ok=True)
fig.savefig(out / "violation_study.png", dpi=80)
