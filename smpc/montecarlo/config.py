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

Every field is validated when the study is built; errors are
:class:`smpc.errors.ValidationError` naming the field with its dotted path
(``process_noise.variance``, ``constraints[2].upper``).
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import tomllib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from smpc.errors import ValidationError
from smpc.validation import real_scalar, square_matrix

__all__ = [
    "NoiseSpec",
    "InitialStateSpec",
    "EstimatorSpec",
    "ConstraintSpec",
    "ControllerSpec",
    "PlantSpec",
    "MetricsSpec",
    "Study",
    "study_from_dict",
    "load_study",
    "apply_overrides",
]

NOISE_KINDS = ("none", "gaussian", "uniform", "truncated_gaussian", "replay")
INITIAL_KINDS = ("fixed", "gaussian", "uniform")
ESTIMATOR_KINDS = ("kalman", "true_state", "measurement")
SIGNALS = ("state", "input", "output")


# --------------------------------------------------------------------------- helpers
def _check_keys(path: str, table: Mapping[str, Any], allowed: tuple[str, ...], required: tuple[str, ...] = ()) -> None:
    if not isinstance(table, Mapping):
        raise ValidationError(path or "study", f"expected a table, got {type(table).__name__}")
    for key in table:
        if key not in allowed:
            raise ValidationError(f"{path}.{key}" if path else key, f"unknown key (allowed: {', '.join(allowed)})")
    for key in required:
        if key not in table:
            raise ValidationError(f"{path}.{key}" if path else key, "required key is missing")


def _float(path: str, value: Any, *, positive: bool = False, nonnegative: bool = False, allow_inf: bool = False) -> float:
    return real_scalar(path, value, positive=positive, nonnegative=nonnegative, allow_inf=allow_inf)


def _int(path: str, value: Any, *, minimum: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValidationError(path, f"expected an integer, got {value!r}")
    if int(value) < minimum:
        raise ValidationError(path, f"must be >= {minimum}, got {value}")
    return int(value)


def _vector(path: str, value: Any, *, nonnegative: bool = False, size: int | None = None) -> tuple[float, ...]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        value = [value]
    if not isinstance(value, (list, tuple, np.ndarray)):
        raise ValidationError(path, f"expected a list of numbers, got {value!r}")
    out = tuple(_float(f"{path}[{i}]", v, nonnegative=nonnegative) for i, v in enumerate(value))
    if not out:
        raise ValidationError(path, "expected at least one value")
    if size is not None and len(out) != size:
        raise ValidationError(path, f"expected {size} values, got {len(out)}")
    return out


def _matrix(path: str, value: Any) -> tuple[tuple[float, ...], ...]:
    if not isinstance(value, (list, tuple)) or not value or not all(isinstance(r, (list, tuple)) for r in value):
        raise ValidationError(path, "expected a matrix (a list of rows)")
    rows = tuple(_vector(f"{path}[{i}]", r) for i, r in enumerate(value))
    if len({len(r) for r in rows}) != 1:
        raise ValidationError(path, "rows have different lengths")
    return rows


def _psd(path: str, rows: tuple[tuple[float, ...], ...]) -> None:
    M = square_matrix(path, rows)
    if not np.allclose(M, M.T, atol=1e-12 * max(1.0, float(np.abs(M).max()))):
        raise ValidationError(path, "expected a symmetric matrix")
    if np.linalg.eigvalsh(0.5 * (M + M.T)).min() < -1e-12 * max(1.0, float(np.abs(M).max())):
        raise ValidationError(path, "expected a positive semidefinite matrix")


def _params_json(path: str, params: Any) -> str:
    """A factory's parameter table as canonical JSON (exact, immutable, hashable)."""
    if not isinstance(params, Mapping):
        raise ValidationError(path, "expected a table")
    try:
        return json.dumps(params, sort_keys=True, separators=(",", ":"), default=_json_default)
    except TypeError as exc:
        raise ValidationError(path, f"values must be numbers, strings, booleans, arrays or tables: {exc}") from exc


# --------------------------------------------------------------------------- specs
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
            d[key] = {k: _plain(v) for k, v in d[key].items() if v is not None}
        if self.estimator.kind != "kalman":
            d["estimator"] = {"kind": self.estimator.kind}
        d["constraints"] = [{k: _plain(v) for k, v in asdict(c).items()} for c in self.constraints]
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
        return json.dumps(d, sort_keys=True, separators=(",", ":"), default=_json_default)

    def fingerprint(self) -> str:
        """SHA-256 of :meth:`identity` (first 16 hex digits)."""
        return hashlib.sha256(self.identity().encode()).hexdigest()[:16]

    def with_runs(self, runs: int) -> "Study":
        return replace(self, runs=_int("runs", runs, minimum=1))

    def with_seed(self, seed: int) -> "Study":
        return replace(self, seed=_int("seed", seed, minimum=0))

    def controller(self, name: str) -> ControllerSpec:
        for c in self.controllers:
            if c.name == name:
                return c
        raise ValidationError("controllers", f"no controller named {name!r}")


def _plain(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_plain(x) for x in v]
    if isinstance(v, float) and math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


# --------------------------------------------------------------------------- parsing
def _noise(path: str, table: Any) -> NoiseSpec:
    if table is None:
        return NoiseSpec()
    _check_keys(path, table, ("kind", "std", "variance", "cov", "bound", "file", "key"), ("kind",))
    kind = table["kind"]
    if kind not in NOISE_KINDS:
        raise ValidationError(f"{path}.kind", f"expected one of {', '.join(NOISE_KINDS)}, got {kind!r}")
    given = [k for k in ("std", "variance", "cov") if k in table]
    if kind == "none":
        extra = [k for k in table if k != "kind"]
        if extra:
            raise ValidationError(f"{path}.{extra[0]}", "not used with kind = 'none'")
        return NoiseSpec()
    if kind == "replay":
        if "file" not in table:
            raise ValidationError(f"{path}.file", "required for kind = 'replay'")
        extra = [k for k in table if k not in ("kind", "file", "key")]
        if extra:
            raise ValidationError(f"{path}.{extra[0]}", "not used with kind = 'replay'")
        if not isinstance(table["file"], str):
            raise ValidationError(f"{path}.file", "expected a path string")
        return NoiseSpec("replay", file=table["file"], key=str(table["key"]) if "key" in table else None)
    for k in ("file", "key"):
        if k in table:
            raise ValidationError(f"{path}.{k}", f"only used with kind = 'replay', not {kind!r}")
    std = cov = bound = None
    if kind == "gaussian":
        if len(given) != 1:
            raise ValidationError(f"{path}.std", "give exactly one of std, variance, cov for a gaussian")
        if "bound" in table:
            raise ValidationError(f"{path}.bound", "not used with kind = 'gaussian' (use truncated_gaussian)")
        if "cov" in table:
            cov = _matrix(f"{path}.cov", table["cov"])
            _psd(f"{path}.cov", cov)
        elif "variance" in table:
            std = tuple(math.sqrt(v) for v in _vector(f"{path}.variance", table["variance"], nonnegative=True))
        else:
            std = _vector(f"{path}.std", table["std"], nonnegative=True)
    elif kind == "uniform":
        if given:
            raise ValidationError(f"{path}.{given[0]}", "not used with kind = 'uniform' (give bound)")
        if "bound" not in table:
            raise ValidationError(f"{path}.bound", "required for kind = 'uniform'")
        bound = _vector(f"{path}.bound", table["bound"], nonnegative=True)
    else:  # truncated_gaussian
        if "cov" in table:
            raise ValidationError(f"{path}.cov", "truncated_gaussian has independent components: give std or variance")
        if len(given) != 1:
            raise ValidationError(f"{path}.std", "give std or variance for a truncated_gaussian")
        if "variance" in table:
            std = tuple(math.sqrt(v) for v in _vector(f"{path}.variance", table["variance"], nonnegative=True))
        else:
            std = _vector(f"{path}.std", table["std"], nonnegative=True)
        if "bound" not in table:
            raise ValidationError(f"{path}.bound", "required for kind = 'truncated_gaussian'")
        bound = _vector(f"{path}.bound", table["bound"], size=len(std))
        if any(b <= 0 for b in bound):
            raise ValidationError(f"{path}.bound", "must be > 0")
    return NoiseSpec(kind, std=std, cov=cov, bound=bound)


def _initial(path: str, table: Any) -> InitialStateSpec:
    if table is None:
        raise ValidationError(path, "required table is missing")
    _check_keys(path, table, ("kind", "mean", "std", "cov", "low", "high"), ("kind",))
    kind = table["kind"]
    if kind not in INITIAL_KINDS:
        raise ValidationError(f"{path}.kind", f"expected one of {', '.join(INITIAL_KINDS)}, got {kind!r}")
    if kind == "uniform":
        for k in ("mean", "std", "cov"):
            if k in table:
                raise ValidationError(f"{path}.{k}", "not used with kind = 'uniform' (give low and high)")
        for k in ("low", "high"):
            if k not in table:
                raise ValidationError(f"{path}.{k}", "required for kind = 'uniform'")
        low = _vector(f"{path}.low", table["low"])
        high = _vector(f"{path}.high", table["high"], size=len(low))
        if any(h < lo for lo, h in zip(low, high)):
            raise ValidationError(f"{path}.high", "must be >= low element-wise")
        return InitialStateSpec("uniform", low=low, high=high)
    for k in ("low", "high"):
        if k in table:
            raise ValidationError(f"{path}.{k}", f"only used with kind = 'uniform', not {kind!r}")
    if "mean" not in table:
        raise ValidationError(f"{path}.mean", "required")
    mean = _vector(f"{path}.mean", table["mean"])
    if kind == "fixed":
        for k in ("std", "cov"):
            if k in table:
                raise ValidationError(f"{path}.{k}", "not used with kind = 'fixed'")
        return InitialStateSpec("fixed", mean=mean)
    if ("std" in table) == ("cov" in table):
        raise ValidationError(f"{path}.std", "give exactly one of std, cov for a gaussian initial state")
    if "std" in table:
        return InitialStateSpec("gaussian", mean=mean, std=_vector(f"{path}.std", table["std"], nonnegative=True, size=len(mean)))
    cov = _matrix(f"{path}.cov", table["cov"])
    _psd(f"{path}.cov", cov)
    if len(cov) != len(mean):
        raise ValidationError(f"{path}.cov", f"expected {len(mean)} x {len(mean)} (as many as mean)")
    return InitialStateSpec("gaussian", mean=mean, cov=cov)


def _cov_entry(path: str, value: Any) -> tuple[Any, ...]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (_float(path, value, nonnegative=True),)
    if isinstance(value, (list, tuple)) and value and isinstance(value[0], (list, tuple)):
        m = _matrix(path, value)
        _psd(path, m)
        return m
    return _vector(path, value, nonnegative=True)


def _estimator(path: str, table: Any) -> EstimatorSpec:
    if table is None:
        return EstimatorSpec()
    _check_keys(path, table, ("kind", "Qn", "Rn", "process_noise"), ("kind",))
    kind = table["kind"]
    if kind not in ESTIMATOR_KINDS:
        raise ValidationError(f"{path}.kind", f"expected one of {', '.join(ESTIMATOR_KINDS)}, got {kind!r}")
    if kind != "kalman":
        extra = [k for k in table if k != "kind"]
        if extra:
            raise ValidationError(f"{path}.{extra[0]}", f"not used with kind = {kind!r}")
        return EstimatorSpec(kind)
    for k in ("Qn", "Rn"):
        if k not in table:
            raise ValidationError(f"{path}.{k}", "required for kind = 'kalman'")
    pn = table.get("process_noise", "disturbance")
    if pn not in ("state", "disturbance"):
        raise ValidationError(f"{path}.process_noise", f"expected 'state' or 'disturbance', got {pn!r}")
    return EstimatorSpec("kalman", _cov_entry(f"{path}.Qn", table["Qn"]), _cov_entry(f"{path}.Rn", table["Rn"]), pn)


def _bound_value(path: str, value: Any) -> float:
    if isinstance(value, str) and value in ("inf", "-inf", "+inf"):
        return float(value)
    return _float(path, value, allow_inf=True)


def _constraints(path: str, items: Any) -> tuple[ConstraintSpec, ...]:
    if items is None:
        return ()
    if not isinstance(items, (list, tuple)):
        raise ValidationError(path, "expected an array of tables ([[constraints]])")
    out: list[ConstraintSpec] = []
    for i, t in enumerate(items):
        p = f"{path}[{i}]"
        _check_keys(p, t, ("name", "signal", "index", "lower", "upper", "p", "tol"), ("name", "signal", "index", "p"))
        if not isinstance(t["name"], str) or not t["name"]:
            raise ValidationError(f"{p}.name", "expected a non-empty string")
        if t["signal"] not in SIGNALS:
            raise ValidationError(f"{p}.signal", f"expected one of {', '.join(SIGNALS)}, got {t['signal']!r}")
        lower = _bound_value(f"{p}.lower", t.get("lower", -math.inf))
        upper = _bound_value(f"{p}.upper", t.get("upper", math.inf))
        if math.isinf(lower) and math.isinf(upper):
            raise ValidationError(f"{p}.upper", "give lower, upper or both")
        if not lower < upper:
            raise ValidationError(f"{p}.upper", f"must be > lower ({lower}), got {upper}")
        pd = _float(f"{p}.p", t["p"])
        if not 0 < pd <= 1:
            raise ValidationError(f"{p}.p", f"must be in (0, 1], got {pd}")
        tol = _float(f"{p}.tol", t.get("tol", 1e-9), nonnegative=True)
        out.append(ConstraintSpec(t["name"], t["signal"], _int(f"{p}.index", t["index"]), lower, upper, pd, tol))
    names = [c.name for c in out]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise ValidationError(f"{path}[{i}].name", f"duplicate constraint name {n!r}")
    return tuple(out)


def _name_ok(s: str) -> bool:
    return bool(s) and all(ch.isalnum() or ch in "_-" for ch in s)


def _controllers(path: str, items: Any) -> tuple[ControllerSpec, ...]:
    if not isinstance(items, (list, tuple)) or not items:
        raise ValidationError(path, "expected at least one [[controllers]] table")
    out: list[ControllerSpec] = []
    for i, t in enumerate(items):
        p = f"{path}[{i}]"
        _check_keys(p, t, ("name", "kind", "params"), ("name", "kind"))
        if not isinstance(t["name"], str) or not _name_ok(t["name"]):
            raise ValidationError(f"{p}.name", "expected a non-empty name of letters, digits, '_' or '-'")
        if not isinstance(t["kind"], str) or not t["kind"]:
            raise ValidationError(f"{p}.kind", "expected a controller kind (string)")
        out.append(ControllerSpec(t["name"], t["kind"], _params_json(f"{p}.params", t.get("params", {}))))
    names = [c.name for c in out]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise ValidationError(f"{path}[{i}].name", f"duplicate controller name {n!r}")
    return tuple(out)


def _metrics(path: str, table: Any) -> MetricsSpec:
    if table is None:
        return MetricsSpec()
    _check_keys(path, table, ("cost_Q", "cost_R", "settling_index", "settling_band"))
    return MetricsSpec(
        _vector(f"{path}.cost_Q", table["cost_Q"], nonnegative=True) if "cost_Q" in table else None,
        _vector(f"{path}.cost_R", table["cost_R"], nonnegative=True) if "cost_R" in table else None,
        _int(f"{path}.settling_index", table.get("settling_index", 0)),
        _float(f"{path}.settling_band", table.get("settling_band", 0.02), positive=True),
    )


_TOP = ("name", "description", "runs", "seed", "Ts", "duration", "steps", "reference", "plant", "initial_state",
        "process_noise", "measurement_noise", "estimator", "constraints", "controllers", "metrics")


def study_from_dict(data: Mapping[str, Any], *, base_dir: str | Path = ".") -> Study:
    """Build and validate a :class:`Study` from a parsed TOML/JSON mapping.

    Parameters
    ----------
    data : mapping
        The study tables (module docstring). ``duration`` [s] or ``steps`` gives the horizon.
    base_dir : path
        Folder for relative replay files.

    Raises
    ------
    ValidationError
        The first wrong field, named by its dotted path.
    """
    _check_keys("", data, _TOP, ("name", "Ts", "plant", "initial_state", "controllers"))
    name = data["name"]
    if not isinstance(name, str) or not _name_ok(name):
        raise ValidationError("name", "expected a non-empty name of letters, digits, '_' or '-'")
    Ts = _float("Ts", data["Ts"], positive=True)
    if ("duration" in data) == ("steps" in data):
        raise ValidationError("duration", "give exactly one of duration [s] and steps")
    if "steps" in data:
        steps = _int("steps", data["steps"], minimum=1)
    else:
        duration = _float("duration", data["duration"], positive=True)
        steps = int(round(duration / Ts))
        if steps < 1:
            raise ValidationError("duration", f"shorter than one sample (Ts = {Ts})")
    plant = data["plant"]
    if not isinstance(plant, Mapping) or "kind" not in plant or not isinstance(plant["kind"], str):
        raise ValidationError("plant.kind", "required (a registered plant kind or 'module:function')")
    desc = data.get("description", "")
    if not isinstance(desc, str):
        raise ValidationError("description", "expected a string")
    ref = data.get("reference")
    return Study(
        name=name,
        runs=_int("runs", data.get("runs", 100), minimum=1),
        seed=_int("seed", data.get("seed", 0)),
        Ts=Ts,
        steps=steps,
        plant=PlantSpec(plant["kind"], _params_json("plant", {k: v for k, v in plant.items() if k != "kind"})),
        initial_state=_initial("initial_state", data["initial_state"]),
        process_noise=_noise("process_noise", data.get("process_noise")),
        measurement_noise=_noise("measurement_noise", data.get("measurement_noise")),
        estimator=_estimator("estimator", data.get("estimator")),
        constraints=_constraints("constraints", data.get("constraints")),
        controllers=_controllers("controllers", data["controllers"]),
        metrics=_metrics("metrics", data.get("metrics")),
        reference=None if ref is None else _vector("reference", ref),
        description=desc,
        base_dir=str(base_dir),
    )


def load_study(path: str | Path, overrides: list[str] | None = None) -> Study:
    """Read a study from a TOML file (``tomllib``); relative replay files resolve against its folder.

    ``overrides`` are ``KEY=VALUE`` assignments applied to the file's mapping before it is checked
    (:func:`apply_overrides`; ``smpc mc run --set``).
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError as exc:
        raise ValidationError("study", f"file not found: {path}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ValidationError("study", f"{path} is not valid TOML: {exc}") from exc
    if overrides:
        data = apply_overrides(data, overrides)
    return study_from_dict(data, base_dir=path.resolve().parent)


def apply_overrides(data: Mapping[str, Any], assignments: list[str]) -> dict[str, Any]:
    """Apply ``KEY=VALUE`` overrides (dotted keys, TOML values) to a study mapping.

    ``"process_noise.variance=[1e-3]"``, ``"duration=2.0"``, ``"controllers[0].params.R=[10]"``,
    ``"estimator={kind='true_state'}"``. A value that is not valid TOML is taken as a string.
    """
    out = copy.deepcopy(dict(data))
    for a in assignments:
        if "=" not in a:
            raise ValidationError("set", f"expected KEY=VALUE, got {a!r}")
        key, raw = a.split("=", 1)
        key = key.strip()
        try:
            value = tomllib.loads(f"v = {raw}")["v"]
        except tomllib.TOMLDecodeError:
            value = raw
        node: Any = out
        parts = key.split(".")
        for j, part in enumerate(parts):
            idx = None
            if part.endswith("]") and "[" in part:
                part, _, num = part[:-1].partition("[")
                try:
                    idx = int(num)
                except ValueError as exc:
                    raise ValidationError(f"set.{key}", "index must be an integer") from exc
            last = j == len(parts) - 1
            if idx is None:
                if last:
                    node[part] = value
                else:
                    node = node.setdefault(part, {})
                    if not isinstance(node, dict):
                        raise ValidationError(f"set.{key}", f"{part} is not a table")
            else:
                seq = node.get(part)
                if not isinstance(seq, list) or idx >= len(seq):
                    raise ValidationError(f"set.{key}", f"{part}[{idx}] does not exist")
                if last:
                    seq[idx] = value
                else:
                    node = seq[idx]
    return out
