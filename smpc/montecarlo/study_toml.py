"""Reading a Monte Carlo study: a TOML file or mapping (the format is in :mod:`smpc.montecarlo.config`) to a :class:`~smpc.montecarlo.config.Study`.

:func:`load_study` reads a file (``tomllib``), :func:`study_from_dict` builds and checks a study from a
mapping (every field; errors name its dotted path), :func:`apply_overrides` applies ``KEY=VALUE``
assignments (``smpc mc run --set``).
"""

from __future__ import annotations

import copy
import math
import tomllib
from pathlib import Path
from typing import Any, Mapping

from smpc.errors import ValidationError
from smpc.montecarlo import config as specs
from smpc.montecarlo.fields import (
    check_keys,
    check_psd,
    checked_float,
    checked_int,
    checked_matrix,
    checked_vector,
    params_json,
)

__all__ = ["study_from_dict", "load_study", "apply_overrides"]


def _noise(path: str, table: Any) -> specs.NoiseSpec:
    if table is None:
        return specs.NoiseSpec()
    check_keys(path, table, ("kind", "std", "variance", "cov", "bound", "file", "key"), ("kind",))
    kind = table["kind"]
    if kind not in specs.NOISE_KINDS:
        raise ValidationError(f"{path}.kind", f"expected one of {', '.join(specs.NOISE_KINDS)}, got {kind!r}")
    given = [k for k in ("std", "variance", "cov") if k in table]
    if kind == "none":
        extra = [k for k in table if k != "kind"]
        if extra:
            raise ValidationError(f"{path}.{extra[0]}", "not used with kind = 'none'")
        return specs.NoiseSpec()
    if kind == "replay":
        if "file" not in table:
            raise ValidationError(f"{path}.file", "required for kind = 'replay'")
        extra = [k for k in table if k not in ("kind", "file", "key")]
        if extra:
            raise ValidationError(f"{path}.{extra[0]}", "not used with kind = 'replay'")
        if not isinstance(table["file"], str):
            raise ValidationError(f"{path}.file", "expected a path string")
        return specs.NoiseSpec("replay", file=table["file"], key=str(table["key"]) if "key" in table else None)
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
            cov = checked_matrix(f"{path}.cov", table["cov"])
            check_psd(f"{path}.cov", cov)
        elif "variance" in table:
            std = tuple(math.sqrt(v) for v in checked_vector(f"{path}.variance", table["variance"], nonnegative=True))
        else:
            std = checked_vector(f"{path}.std", table["std"], nonnegative=True)
    elif kind == "uniform":
        if given:
            raise ValidationError(f"{path}.{given[0]}", "not used with kind = 'uniform' (give bound)")
        if "bound" not in table:
            raise ValidationError(f"{path}.bound", "required for kind = 'uniform'")
        bound = checked_vector(f"{path}.bound", table["bound"], nonnegative=True)
    else:  # truncated_gaussian
        if "cov" in table:
            raise ValidationError(f"{path}.cov", "truncated_gaussian has independent components: give std or variance")
        if len(given) != 1:
            raise ValidationError(f"{path}.std", "give std or variance for a truncated_gaussian")
        if "variance" in table:
            std = tuple(math.sqrt(v) for v in checked_vector(f"{path}.variance", table["variance"], nonnegative=True))
        else:
            std = checked_vector(f"{path}.std", table["std"], nonnegative=True)
        if "bound" not in table:
            raise ValidationError(f"{path}.bound", "required for kind = 'truncated_gaussian'")
        bound = checked_vector(f"{path}.bound", table["bound"], size=len(std))
        if any(b <= 0 for b in bound):
            raise ValidationError(f"{path}.bound", "must be > 0")
    return specs.NoiseSpec(kind, std=std, cov=cov, bound=bound)


def _initial(path: str, table: Any) -> specs.InitialStateSpec:
    if table is None:
        raise ValidationError(path, "required table is missing")
    check_keys(path, table, ("kind", "mean", "std", "cov", "low", "high"), ("kind",))
    kind = table["kind"]
    if kind not in specs.INITIAL_KINDS:
        raise ValidationError(f"{path}.kind", f"expected one of {', '.join(specs.INITIAL_KINDS)}, got {kind!r}")
    if kind == "uniform":
        for k in ("mean", "std", "cov"):
            if k in table:
                raise ValidationError(f"{path}.{k}", "not used with kind = 'uniform' (give low and high)")
        for k in ("low", "high"):
            if k not in table:
                raise ValidationError(f"{path}.{k}", "required for kind = 'uniform'")
        low = checked_vector(f"{path}.low", table["low"])
        high = checked_vector(f"{path}.high", table["high"], size=len(low))
        if any(h < lo for lo, h in zip(low, high)):
            raise ValidationError(f"{path}.high", "must be >= low element-wise")
        return specs.InitialStateSpec("uniform", low=low, high=high)
    for k in ("low", "high"):
        if k in table:
            raise ValidationError(f"{path}.{k}", f"only used with kind = 'uniform', not {kind!r}")
    if "mean" not in table:
        raise ValidationError(f"{path}.mean", "required")
    mean = checked_vector(f"{path}.mean", table["mean"])
    if kind == "fixed":
        for k in ("std", "cov"):
            if k in table:
                raise ValidationError(f"{path}.{k}", "not used with kind = 'fixed'")
        return specs.InitialStateSpec("fixed", mean=mean)
    if ("std" in table) == ("cov" in table):
        raise ValidationError(f"{path}.std", "give exactly one of std, cov for a gaussian initial state")
    if "std" in table:
        return specs.InitialStateSpec("gaussian", mean=mean, std=checked_vector(f"{path}.std", table["std"], nonnegative=True, size=len(mean)))
    cov = checked_matrix(f"{path}.cov", table["cov"])
    check_psd(f"{path}.cov", cov)
    if len(cov) != len(mean):
        raise ValidationError(f"{path}.cov", f"expected {len(mean)} x {len(mean)} (as many as mean)")
    return specs.InitialStateSpec("gaussian", mean=mean, cov=cov)


def _cov_entry(path: str, value: Any) -> tuple[Any, ...]:
    if isinstance(value, (int, float)) and not isinstance(value, bool):
        return (checked_float(path, value, nonnegative=True),)
    if isinstance(value, (list, tuple)) and value and isinstance(value[0], (list, tuple)):
        m = checked_matrix(path, value)
        check_psd(path, m)
        return m
    return checked_vector(path, value, nonnegative=True)


def _estimator(path: str, table: Any) -> specs.EstimatorSpec:
    if table is None:
        return specs.EstimatorSpec()
    check_keys(path, table, ("kind", "Qn", "Rn", "process_noise"), ("kind",))
    kind = table["kind"]
    if kind not in specs.ESTIMATOR_KINDS:
        raise ValidationError(f"{path}.kind", f"expected one of {', '.join(specs.ESTIMATOR_KINDS)}, got {kind!r}")
    if kind != "kalman":
        extra = [k for k in table if k != "kind"]
        if extra:
            raise ValidationError(f"{path}.{extra[0]}", f"not used with kind = {kind!r}")
        return specs.EstimatorSpec(kind)
    for k in ("Qn", "Rn"):
        if k not in table:
            raise ValidationError(f"{path}.{k}", "required for kind = 'kalman'")
    pn = table.get("process_noise", "disturbance")
    if pn not in ("state", "disturbance"):
        raise ValidationError(f"{path}.process_noise", f"expected 'state' or 'disturbance', got {pn!r}")
    return specs.EstimatorSpec("kalman", _cov_entry(f"{path}.Qn", table["Qn"]), _cov_entry(f"{path}.Rn", table["Rn"]), pn)


def _bound_value(path: str, value: Any) -> float:
    if isinstance(value, str) and value in ("inf", "-inf", "+inf"):
        return float(value)
    return checked_float(path, value, allow_inf=True)


def _constraints(path: str, items: Any) -> tuple[specs.ConstraintSpec, ...]:
    if items is None:
        return ()
    if not isinstance(items, (list, tuple)):
        raise ValidationError(path, "expected an array of tables ([[constraints]])")
    out: list[specs.ConstraintSpec] = []
    for i, t in enumerate(items):
        p = f"{path}[{i}]"
        check_keys(p, t, ("name", "signal", "index", "lower", "upper", "p", "tol"), ("name", "signal", "index", "p"))
        if not isinstance(t["name"], str) or not t["name"]:
            raise ValidationError(f"{p}.name", "expected a non-empty string")
        if t["signal"] not in specs.SIGNALS:
            raise ValidationError(f"{p}.signal", f"expected one of {', '.join(specs.SIGNALS)}, got {t['signal']!r}")
        lower = _bound_value(f"{p}.lower", t.get("lower", -math.inf))
        upper = _bound_value(f"{p}.upper", t.get("upper", math.inf))
        if math.isinf(lower) and math.isinf(upper):
            raise ValidationError(f"{p}.upper", "give lower, upper or both")
        if not lower < upper:
            raise ValidationError(f"{p}.upper", f"must be > lower ({lower}), got {upper}")
        pd = checked_float(f"{p}.p", t["p"])
        if not 0 < pd <= 1:
            raise ValidationError(f"{p}.p", f"must be in (0, 1], got {pd}")
        tol = checked_float(f"{p}.tol", t.get("tol", 1e-9), nonnegative=True)
        out.append(specs.ConstraintSpec(t["name"], t["signal"], checked_int(f"{p}.index", t["index"]), lower, upper, pd, tol))
    names = [c.name for c in out]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise ValidationError(f"{path}[{i}].name", f"duplicate constraint name {n!r}")
    return tuple(out)


def _name_ok(s: str) -> bool:
    return bool(s) and all(ch.isalnum() or ch in "_-" for ch in s)


def _controllers(path: str, items: Any) -> tuple[specs.ControllerSpec, ...]:
    if not isinstance(items, (list, tuple)) or not items:
        raise ValidationError(path, "expected at least one [[controllers]] table")
    out: list[specs.ControllerSpec] = []
    for i, t in enumerate(items):
        p = f"{path}[{i}]"
        check_keys(p, t, ("name", "kind", "params"), ("name", "kind"))
        if not isinstance(t["name"], str) or not _name_ok(t["name"]):
            raise ValidationError(f"{p}.name", "expected a non-empty name of letters, digits, '_' or '-'")
        if not isinstance(t["kind"], str) or not t["kind"]:
            raise ValidationError(f"{p}.kind", "expected a controller kind (string)")
        out.append(specs.ControllerSpec(t["name"], t["kind"], params_json(f"{p}.params", t.get("params", {}))))
    names = [c.name for c in out]
    for i, n in enumerate(names):
        if names.index(n) != i:
            raise ValidationError(f"{path}[{i}].name", f"duplicate controller name {n!r}")
    return tuple(out)


def _metrics(path: str, table: Any) -> specs.MetricsSpec:
    if table is None:
        return specs.MetricsSpec()
    check_keys(path, table, ("cost_Q", "cost_R", "settling_index", "settling_band"))
    return specs.MetricsSpec(
        checked_vector(f"{path}.cost_Q", table["cost_Q"], nonnegative=True) if "cost_Q" in table else None,
        checked_vector(f"{path}.cost_R", table["cost_R"], nonnegative=True) if "cost_R" in table else None,
        checked_int(f"{path}.settling_index", table.get("settling_index", 0)),
        checked_float(f"{path}.settling_band", table.get("settling_band", 0.02), positive=True),
    )


_TOP = ("name", "description", "runs", "seed", "Ts", "duration", "steps", "reference", "plant", "initial_state",
        "process_noise", "measurement_noise", "estimator", "constraints", "controllers", "metrics")


def study_from_dict(data: Mapping[str, Any], *, base_dir: str | Path = ".") -> specs.Study:
    """Build and validate a :class:`specs.Study` from a parsed TOML/JSON mapping.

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
    check_keys("", data, _TOP, ("name", "Ts", "plant", "initial_state", "controllers"))
    name = data["name"]
    if not isinstance(name, str) or not _name_ok(name):
        raise ValidationError("name", "expected a non-empty name of letters, digits, '_' or '-'")
    Ts = checked_float("Ts", data["Ts"], positive=True)
    if ("duration" in data) == ("steps" in data):
        raise ValidationError("duration", "give exactly one of duration [s] and steps")
    if "steps" in data:
        steps = checked_int("steps", data["steps"], minimum=1)
    else:
        duration = checked_float("duration", data["duration"], positive=True)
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
    return specs.Study(
        name=name,
        runs=checked_int("runs", data.get("runs", 100), minimum=1),
        seed=checked_int("seed", data.get("seed", 0)),
        Ts=Ts,
        steps=steps,
        plant=specs.PlantSpec(plant["kind"], params_json("plant", {k: v for k, v in plant.items() if k != "kind"})),
        initial_state=_initial("initial_state", data["initial_state"]),
        process_noise=_noise("process_noise", data.get("process_noise")),
        measurement_noise=_noise("measurement_noise", data.get("measurement_noise")),
        estimator=_estimator("estimator", data.get("estimator")),
        constraints=_constraints("constraints", data.get("constraints")),
        controllers=_controllers("controllers", data["controllers"]),
        metrics=_metrics("metrics", data.get("metrics")),
        reference=None if ref is None else checked_vector("reference", ref),
        description=desc,
        base_dir=str(base_dir),
    )


def load_study(path: str | Path, overrides: list[str] | None = None) -> specs.Study:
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
