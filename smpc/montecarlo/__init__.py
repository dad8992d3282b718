"""Monte Carlo engine for constraint-violation studies (issue 5).

A study (:class:`Study`, declared in TOML: :func:`load_study`) simulates one or
more controllers over ``runs`` seeded realisations of the initial state and the
noise, estimates per constraint, per time step and overall violation
probabilities with exact Clopper-Pearson intervals against the design
probability, exit-code histograms, cost / settling time / peak statistics with
bootstrap intervals and solve-time distributions, and stores everything in a
resumable directory (:func:`run_study`). Runners: plain loop, JAX batched
(fixed linear laws), batched policy calls (:mod:`.batch`, e.g. a compiled QP), process pool, Dask
distributed (:mod:`.engine`).
:func:`smpc.montecarlo.report.make_report` renders the plots and a markdown summary.
"""

from smpc.montecarlo.batch import BatchAnswer, BatchPolicy, batch_policy_of, batched_policy_loop
from smpc.montecarlo.config import (
    ConstraintSpec,
    ControllerSpec,
    EstimatorSpec,
    InitialStateSpec,
    MetricsSpec,
    NoiseSpec,
    PlantSpec,
    Study,
)
from smpc.montecarlo.engine import RUNNERS, ResolvedStudy, StudyOutcome, resolve_study, run_study
from smpc.montecarlo.loop import STATUS_NAMES, ClosedLoop, RunRecord, run_seed, simulate_run
from smpc.montecarlo.noise import RunInputs, draw_run_inputs, run_seeds
from smpc.montecarlo.registry import (
    LinearFeedback,
    PlantModel,
    controller_kinds,
    plant_kinds,
    register_controller,
    register_plant,
)
from smpc.montecarlo.stats import (
    BootstrapSummary,
    ViolationEstimate,
    bootstrap_mean,
    clopper_pearson,
    estimate_violation,
    exit_code_histogram,
)
from smpc.montecarlo.store import StudyStore, write_npz
from smpc.montecarlo.study_toml import apply_overrides, load_study, study_from_dict

__all__ = [
    "Study", "NoiseSpec", "InitialStateSpec", "EstimatorSpec", "ConstraintSpec", "ControllerSpec", "PlantSpec",
    "MetricsSpec", "study_from_dict", "load_study", "apply_overrides",
    "BatchAnswer", "BatchPolicy", "batch_policy_of", "batched_policy_loop",
    "RUNNERS", "ResolvedStudy", "StudyOutcome", "resolve_study", "run_study",
    "STATUS_NAMES", "ClosedLoop", "RunRecord", "run_seed", "simulate_run",
    "RunInputs", "draw_run_inputs", "run_seeds",
    "LinearFeedback", "PlantModel", "register_plant", "register_controller", "plant_kinds", "controller_kinds",
    "BootstrapSummary", "ViolationEstimate", "bootstrap_mean", "clopper_pearson", "estimate_violation",
    "exit_code_histogram", "StudyStore", "write_npz",
]
