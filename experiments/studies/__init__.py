"""Shipped Monte Carlo studies and the arm's plant kinds for :mod:`smpc.montecarlo`.

Studies
-------
Every ``*.toml`` file in this folder is a shipped study, named by its stem
(``arm_lqr``, ``arm_mpc``, ``arm_nominal``); :func:`register_study` adds one
from elsewhere (the ``chapter6`` study is registered this way, or by dropping
``chapter6.toml`` here, once the stochastic MPC controllers exist and have
registered their kinds with :func:`smpc.montecarlo.register_controller`).
:func:`get_study` accepts a registered name or a path to a TOML file.

Plant kinds (registered on import)
----------------------------------
``flexible_arm``
    The linear arm model (3.62), exact ZOH at the study's ``Ts``, additive torque noise
    (``F = B``). Parameters: ``params`` (set name or file, default ``"default"``), ``n_modes``
    (default 1), ``inertia`` (``"3.20"`` or ``"offsets"``).
``virtual_rig``
    :class:`plants.flexible_arm.rig.VirtualRig` with effects, advanced over each sample with
    the noise torque held; the controllers are designed on the 1-mode (or ``n_modes``) linear
    model. Parameters: ``params``, ``n_modes``, ``effects`` (list of effect ids or tables
    ``{id = "friction", ...parameters}``), ``saturation``, ``theta_noise_std``, ``w_noise_std``
    [V], ``quantize``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from smpc.errors import ValidationError
from smpc.montecarlo import Study, load_study, register_controller, register_plant
from smpc.montecarlo.registry import PlantModel

__all__ = ["STUDY_DIR", "study_names", "study_path", "register_study", "get_study", "flexible_arm_plant",
           "virtual_rig_plant"]

STUDY_DIR = Path(__file__).resolve().parent
_EXTRA: dict[str, Path] = {}


def study_names() -> list[str]:
    """Names of the shipped and registered studies, sorted."""
    return sorted({p.stem for p in STUDY_DIR.glob("*.toml")} | set(_EXTRA))


def study_path(name: str) -> Path:
    """TOML file of a study name (field ``study`` in the error when unknown)."""
    if name in _EXTRA:
        return _EXTRA[name]
    p = STUDY_DIR / f"{name}.toml"
    if p.is_file():
        return p
    raise ValidationError("study", f"unknown study {name!r}; shipped: {', '.join(study_names())} (or give a .toml file)")


def register_study(name: str, path: str | Path) -> None:
    """Make ``name`` refer to the TOML file ``path``."""
    p = Path(path)
    if not p.is_file():
        raise ValidationError("path", f"no such study file: {p}")
    _EXTRA[name] = p


def get_study(name_or_path: str | Path) -> Study:
    """Load a registered study by name, or a TOML file by path."""
    s = str(name_or_path)
    if s.endswith(".toml") or Path(s).is_file():
        return load_study(s)
    return load_study(study_path(s))


def _check(params: dict[str, Any], allowed: tuple[str, ...]) -> None:
    for k in params:
        if k not in allowed:
            raise ValidationError(f"plant.{k}", f"unknown parameter (allowed: {', '.join(allowed)})")


def flexible_arm_plant(params: dict[str, Any], study: Study) -> PlantModel:
    """Plant kind ``flexible_arm`` (module docstring)."""
    from plants.flexible_arm.model import arm_model

    _check(params, ("params", "n_modes", "inertia"))
    model = arm_model(params.get("params", "default"), int(params.get("n_modes", 1)),
                      inertia=params.get("inertia", "3.20"))
    return PlantModel(model.discrete(study.Ts), None,
                      {"plant": "flexible_arm", "params": model.params.name, "n_modes": model.n_modes,
                       "inertia": model.inertia})


def virtual_rig_plant(params: dict[str, Any], study: Study) -> PlantModel:
    """Plant kind ``virtual_rig`` (module docstring)."""
    from plants.flexible_arm.effects import make_effect
    from plants.flexible_arm.model import arm_model
    from plants.flexible_arm.rig import VirtualRig

    _check(params, ("params", "n_modes", "effects", "saturation", "theta_noise_std", "w_noise_std", "quantize"))
    effects = []
    for j, e in enumerate(params.get("effects", [])):
        if isinstance(e, str):
            effects.append(make_effect(e))
        elif isinstance(e, dict) and "id" in e:
            effects.append(make_effect(e["id"], **{k: v for k, v in e.items() if k != "id"}))
        else:
            raise ValidationError(f"plant.effects[{j}]", "expected an effect id or a table with 'id'")
    pset = params.get("params", "default")
    rig = VirtualRig(pset, effects, saturation=bool(params.get("saturation", True)),
                     theta_noise_std=float(params.get("theta_noise_std", 0.0)),
                     w_noise_std=float(params.get("w_noise_std", 0.0)), quantize=bool(params.get("quantize", True)))
    design = arm_model(pset, int(params.get("n_modes", 1)))
    return PlantModel(design.discrete(study.Ts), rig,
                      {"plant": "virtual_rig", "params": rig.params.name, "effects": sorted(rig.effects)})


register_plant("flexible_arm", "experiments.studies:flexible_arm_plant")
# the stochastic MPC of chapter 6 and its nominal counterpart (experiments/chapter6.py)
register_controller("smpc_sdp", "experiments.chapter6:smpc_sdp_controller")
register_controller("nominal_mpc", "experiments.chapter6:nominal_mpc_controller")
register_controller("smpc_qp", "experiments.chapter6:smpc_qp_controller")
# the same controller answered by the compiled C ladder of rt (batch runner: one C call per time step)
register_controller("smpc_qp_c", "experiments.chapter6:smpc_qp_c_controller")
register_controller("smpc_sdp_c", "experiments.chapter6:smpc_sdp_c_controller")
register_plant("virtual_rig", "experiments.studies:virtual_rig_plant")
