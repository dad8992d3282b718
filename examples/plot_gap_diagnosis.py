"""
Diagnosing a sim-to-real gap
============================

Two rig logs ship with the examples (``examples/data/``, written by ``make_gap_logs.py``):
a training experiment (steps and a chirp) and a held-out one (a multisine), both from a rig
whose drive gives 10 % less torque than commanded. The diagnosis compares each log with the
control model driven by the logged input (multiple shooting), fits each candidate effect of
the arm's library on the training log and ranks the candidates by how far they shrink the
held-out gap (``smpc gap diagnose`` on the command line). ``SMPC_EXAMPLE_SIZE=small``
restricts the library to two candidates.
"""
import os
from pathlib import Path

import matplotlib.pyplot as plt

import smpc
from plants.flexible_arm.gap_library import ArmCandidateLibrary
from plants.flexible_arm.gap_log_data import gap_data_from_log
from plants.flexible_arm.logs import read_log

small = os.environ.get("SMPC_EXAMPLE_SIZE") == "small"
out = Path(os.environ.get("SMPC_EXAMPLE_OUT", "outputs/examples"))
try:
    data = Path(__file__).resolve().parent / "data"
except NameError:                                     # run by the gallery: the working directory is examples/
    data = Path("data").resolve()
train = [gap_data_from_log(read_log(data / "gap_train.csv"), "steps_chirp")]
test = [gap_data_from_log(read_log(data / "gap_test.csv"), "multisine")]
candidates = ("torque_gain", "sensor_offset") if small else None
d = smpc.diagnose(train, test, ArmCandidateLibrary("default", "linear", candidates), smpc.GapConfig())
print(f"verdict: {d.verdict} ({d.reason})")
print(f"held-out gap {d.gap_before:.3g} -> {d.ranking[0].gap_after:.3g} (noise floor {d.gap_floor:.3g})")

fig, ax = plt.subplots(figsize=(6, 3.5))
names = [r.effect for r in d.ranking]
ax.barh(names, [100 * r.shrink for r in d.ranking], color=["C2" if r.accepted else "C7" for r in d.ranking])
ax.invert_yaxis()
ax.set(xlabel="held-out gap shrink [%]", title=f"verdict: {d.verdict} (green: accepted)")
fig.tight_layout()
out.mkdir(parents=True, exist_ok=True)
fig.savefig(out / "gap_diagnosis.png", dpi=80)
