"""Regenerates the pair of rig logs that ``plot_gap_diagnosis.py`` diagnoses.

The virtual rig of the arm with one unmodelled effect, a drive that gives 10 % less torque
than commanded (``torque_gain``, gain 0.9); 1.5 s at Ts = 2 ms, the noise of the gap benchmark.
A training experiment (steps + chirp, seed 1) and a held-out one (multisine, seed 3).
``python examples/data/make_gap_logs.py`` rewrites both (the test suite checks that the shipped
files are what this script writes).
"""
from pathlib import Path

from experiments.gap_benchmark import ExperimentConfig, make_experiment
from plants.flexible_arm.effects import make_effect
from plants.flexible_arm.logs import write_log

HERE = Path(__file__).resolve().parent
LOGS = {"gap_train.csv": ("steps_chirp", 1), "gap_test.csv": ("multisine", 3)}


def write_logs(folder: Path = HERE) -> list[Path]:
    """Write both logs (CSV + JSON sidecar) into ``folder``; returns the CSV paths."""
    effect = [make_effect("torque_gain", gain=0.9)]
    cfg = ExperimentConfig(duration_s=1.5)
    return [write_log(folder / name, make_experiment(shape, effect, seed, cfg)) for name, (shape, seed) in LOGS.items()]


if __name__ == "__main__":
    for p in write_logs():
        print(f"wrote {p}")
