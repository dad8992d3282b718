"""Monte Carlo study configuration: frozen dataclasses, TOML loading, validation.

A *study* is one plant, one noise model, one initial-state distribution, one
estimator, a list of chance constraints whose violation is estimated and one or
more controllers, all simulated over the same ``runs`` realisations (common
random numbers: run ``i`` of every controller sees the same initial state and
the same noise sequences). It is declared in TOML::

    name = "arm_lqr"
    runs = 200                        # default number of runs (CLI --runs overrides)
    seed = 20090601                   # root of numpy.random.SeedSequence (CLI --seed overrides)
    Ts = 0.02                         # sample time [s]
    duration = 5.0                    # simulated time [s]; K = round(duration / Ts) steps
    reference = [0.0, 0.0, 0.0, 0.0]  # target state (controllers' ref), optional

    [plant]                           # kind: a registered plant kind (smpc.montecarlo.registry)
    kind = "flexible_arm"             # other keys are the plant factory's parameters
    n_modes = 1

    [initial_state]                   # fixed | gaussian | uniform
    kind = "gaussian"
    mean = [-1.5707963267948966, 0, 0, 0]
    std = [0.0175, 0, 0, 0]           # or cov = [[...]] (n x n)

    [process_noise]                   # none | gaussian | uniform | truncated_gaussian | replay
    kind = "gaussian"                 # w_k, q values per step, held over the sample
    variance = [4e-4]                 # or std = [...], or cov = [[...]]

    [measurement_noise]               # same kinds, p values per step, added to y_k
    kind = "gaussian"
    std = [5e-4, 2e-4]

    [estimator]                       # kalman | true_state | measurement
    kind = "kalman"
    Qn = [4e-4]                       # covariance (diagonal or matrix) of w (process_noise = "disturbance")
    Rn = [2.5e-7, 4e-8]

    [[constraints]]                   # the chance constraints whose violation is estimated
    name = "chi2"
    signal = "state"                  # state (x_{k+1}) | input (u_k) | output (C x_{k+1})
    index = 1                         # 0-based
    lower = -0.0021                   # violated when value < lower - tol or value > upper + tol
    upper = 0.0021
    p = 0.6                           # design probability (6.2)
    tol = 1e-9                        # optional (default 1e-9): solver tolerance, signal units

    [[controllers]]
    name = "lqr"                      # label in the results
    kind = "lqr"                      # a registered controller kind or "module:function"
    [controllers.params]              # the factory's parameters
    Q = [50, 1, 1, 1]
    R = [100]

    [metrics]                         # all optional
    cost_Q = [50, 1, 1, 1]            # stage cost (x-r)'Q(x-r) + u'R u (default: zeros / none)
    cost_R = [100]
    settling_index = 0                # state whose settling time is measured (default 0)
    settling_band = 0.02              # relative band (2 %)

The TOML is read by :mod:`smpc.montecarlo.study_toml` (:func:`~smpc.montecarlo.study_toml.load_study`);
every field is validated when the study is built; errors are
:class:`smpc.errors.ValidationError` naming the field with its dotted path
(``process_noise.variance``, ``constraints[2].upper``).
"""


from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field, replace
from typing import Any

from smpc.errors import ValidationError
from smpc.montecarlo.fields import checked_int, json_default, plain

__all__ = [
    "NoiseSpec",
    "InitialStateSpec",
    "EstimatorSpec",
    "ConstraintSpec",
    "ControllerSpec",
    "PlantSpec",
    "MetricsSpec",
    "Study",
]

NOISE_KINDS = ("none", "gaussian", "uniform", "truncated_gaussian", "replay")
INITIAL_KINDS = ("fixed", "gaussian", "uniform")
ESTIMATOR_KINDS = ("kalman", "true_state", "measurement")
SIGNALS = ("state", "input", "output")


@dataclass(frozen=True)
class NoiseSpec:
    """A white noise sequence (process ``w_k`` or measurement ``v_k``), i.i.d. over steps and runs.

    Attributes
    ----------
    kind : {"none", "gaussian", "uniform", "truncated_gaussian", "replay"}
        ``gaussian``: zero mean, covariance ``cov`` (or ``diag(std**2)``).
        ``uniform``: independent components uniform on ``[-bound, bound]``.
        ``truncated_gaussian``: independent components N(0, std^2) truncated to ``[-bound, bound]``.
        ``replay``: values read from ``file`` (``.npy``, or ``.npz`` with array ``key``) of shape
        ``(K_file, q)`` (the same sequence every run) or ``(R_file, K_file, q)`` (run ``i`` uses
        ``i mod R_file``); ``K_file >= K``.
    std : tuple of float or None
        Standard deviations per component [signal units].
    cov : tuple of tuples or None
        Full covariance (gaussian only).
    bound : tuple of float or None
        Half-widths [signal units] (uniform, truncated_gaussian).
    file, key : str or None
        Replay source (a relative path is relative to the study file).
    """

    kind: str = "none"
    std: tuple[float, ...] | None = None
    cov: tuple[tuple[float, ...], ...] | None = None
    bound: tuple[float, ...] | None = None
    file: str | None = None
    key: str | None = None

    def size(self) -> int | None:
        """Number of components implied by the parameters (``None`` for none/replay)."""
        if self.cov is not None:
            return len(self.cov)
        if self.std is not None:
            return len(self.std)
        if self.bound is not None:
            return len(self.bound)
        return None


@dataclass(frozen=True)
class InitialStateSpec:
    """Distribution of ``x(0)``: ``fixed`` at ``mean``, ``gaussian`` (``std`` or ``cov``) or ``uniform`` on [low, high]."""

    kind: str = "fixed"
    mean: tuple[float, ...] | None = None
    std: tuple[float, ...] | None = None
    cov: tuple[tuple[float, ...], ...] | None = None
    low: tuple[float, ...] | None = None
    high: tuple[float, ...] | None = None


@dataclass(frozen=True)
class EstimatorSpec:
    """What the controller receives.

    ``kalman``: the steady-state Kalman filter (5.13) of the design model with process-noise
    covariance ``Qn`` (of ``w`` when ``process_noise="disturbance"``, of the state when
    ``"state"``) and measurement-noise covariance ``Rn`` (diagonals or matrices); its prior for
    the first measurement is the initial-state mean. ``true_state``: the plant state.
    ``measurement``: the noisy measurement ``y_k``.
    """

    kind: str = "true_state"
    Qn: tuple[Any, ...] | None = None
    Rn: tuple[Any, ...] | None = None
    process_noise: str = "disturbance"


@dataclass(frozen=True)
class ConstraintSpec:
    """A chance constraint ``P(signal outside [lower, upper]) <= p`` whose violation is estimated.

    Attributes
    ----------
    name : str
    signal : {"state", "input", "output"}
        At step ``k = 0..K-1``: the state ``x_{k+1}`` (the state the step's input produces),
        the input ``u_k``, or the noise-free output ``C x_{k+1}``.
    index : int
        Component (0-based).
    lower, upper : float
        Bounds (``-inf`` / ``inf`` for a one-sided constraint).
    p : float
        Design violation probability in (0, 1].
    tol : float
        A value within ``tol`` of a bound is not a violation (solver tolerances; default 1e-9,
        signal units).
    """

    name: str
    signal: str
    index: int
    lower: float
    upper: float
    p: float
    tol: float = 1e-9


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of the study: a label, a kind (registered or ``module:function``) and its parameters."""

    name: str
    kind: str
    params_json: str = "{}"

    def param_dict(self) -> dict[str, Any]:
        """Parameters as a fresh plain ``dict`` (lists for arrays)."""
        return json.loads(self.params_json)


@dataclass(frozen=True)
class PlantSpec:
    """The plant: a registered kind (or ``module:function``) and its parameters."""

    kind: str
    params_json: str = "{}"

    def param_dict(self) -> dict[str, Any]:
        """Parameters as a fresh plain ``dict``."""
        return json.loads(self.params_json)


@dataclass(frozen=True)
class MetricsSpec:
    """Per-run performance metrics: stage-cost weights (diagonals) and the settling-time signal."""

    cost_Q: tuple[float, ...] | None = None
    cost_R: tuple[float, ...] | None = None
    settling_index: int = 0
    settling_band: float = 0.02


@dataclass(frozen=True)
class Study:
    """A complete Monte Carlo study (see the module docstring for the TOML form).

    Attributes
    ----------
    name : str
    runs : int
        Number of runs R.
    seed : int
        Root entropy; run ``i`` uses ``SeedSequence(seed).spawn(runs)[i]``.
    Ts : float
        Sample time [s].
    steps : int
        Closed-loop steps K per run.
    plant, initial_state, process_noise, measurement_noise, estimator, constraints, controllers, metrics
        The parts (see their classes).
    reference : tuple of float or None
        Target state handed to the controllers (``None``: the origin).
    description : str
    base_dir : str
        Folder against which relative replay files are resolved (not part of the identity).
    """

    name: str
    runs: int
    seed: int
    Ts: float
    steps: int
    plant: PlantSpec
    initial_state: InitialStateSpec
    process_noise: NoiseSpec
    measurement_noise: NoiseSpec
    estimator: EstimatorSpec
    constraints: tuple[ConstraintSpec, ...]
    controllers: tuple[ControllerSpec, ...]
    metrics: MetricsSpec = MetricsSpec()
    reference: tuple[float, ...] | None = None
    description: str = ""
    base_dir: str = field(default=".", compare=False)

    @property
    def duration(self) -> float:
        """Simulated time ``K Ts`` [s]."""
        return self.steps * self.Ts

    def to_dict(self) -> dict[str, Any]:
        """Plain, JSON-serialisable form (``study_from_dict(s.to_dict())`` round-trips)."""
        d = asdict(self)
        d.pop("base_dir")
        d["seed"] = self.seed
        d.pop("steps")
        d["duration"] = self.duration
        d["plant"] = {"kind": self.plant.kind, **self.plant.param_dict()}
        d["controllers"] = [{"name": c.name, "kind": c.kind, "params": c.param_dict()} for c in self.controllers]
        for key in ("initial_state", "process_noise", "measurement_noise", "estimator", "metrics"):
            d[key] = {k: plain(v) for k, v in d[key].items() if v is not None}
        if self.estimator.kind != "kalman":
            d["estimator"] = {"kind": self.estimator.kind}
        d["constraints"] = [{k: plain(v) for k, v in asdict(c).items()} for c in self.constraints]
        if d["reference"] is None:
            d.pop("reference")
        else:
            d["reference"] = list(d["reference"])
        return d

    def identity(self, *, include_runs: bool = False) -> str:
        """Canonical JSON of everything that determines the results (``runs`` optional: more runs extend a study)."""
        d = self.to_dict()
        if not include_runs:
            d.pop("runs")
        return json.dumps(d, sort_keys=True, separators=(",", ":"), default=json_default)

    def fingerprint(self) -> str:
        """SHA-256 of :meth:`identity` (first 16 hex digits)."""
        return hashlib.sha256(self.identity().encode()).hexdigest()[:16]

    def with_runs(self, runs: int) -> "Study":
        return replace(self, runs=checked_int("runs", runs, minimum=1))

    def with_seed(self, seed: int) -> "Study":
        return replace(self, seed=checked_int("seed", seed, minimum=0))

    def controller(self, name: str) -> ControllerSpec:
        for c in self.controllers:
            if c.name == name:
                return c
        raise ValidationError("controllers", f"no controller named {name!r}")
