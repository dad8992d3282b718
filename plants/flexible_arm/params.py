"""Physical parameters of the flexible arm, with units and provenance.

Two named sets ship with the package (see ``../shared/REFERENCE.md`` section 1):

``default`` (alias ``section_4_2``)
    Inertias from the part tables of Section 4.2 (J0 = 5.7775e-4, Jp = 1.1606e-4),
    Mp = 0.163 (Table 4.1), rho = 0.09, I = 2.95e-11 and E = 6.4081 GPa.
    Reproduces the thesis's natural frequencies (45.65, 114.47, 266.47 rad/s)
    and its deflection-constraint pairs.
``table_4_11``
    Table 4.11 exactly as printed (J0 = 0.0016, Jp = 1.73e-5, Mp = 0.155);
    its first frequency is about 30.5 rad/s, not 45.65.

A set can also be read from a TOML or JSON file (:func:`load_parameters`).
All quantities are SI: m, kg, kg/m, Pa, m^4, kg m^2, N m, rad/s.
"""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import dataclass, field, replace
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

from smpc.errors import ValidationError
from smpc.validation import real_scalar

__all__ = [
    "ArmParameters",
    "PARAMETER_SETS",
    "get_parameters",
    "load_parameters",
    "resolve_parameters",
    "FIELD_UNITS",
]

# field -> (unit, description); the order is the order of tables and files.
FIELD_UNITS: Mapping[str, tuple[str, str]] = MappingProxyType({
    "L": ("m", "beam length"),
    "rho": ("kg/m", "linear mass density of the beam"),
    "E": ("Pa", "Young's modulus of the beam"),
    "I": ("m^4", "second moment of area of the beam cross-section"),
    "J0": ("kg m^2", "hub inertia J_hub + J_fork"),
    "Mp": ("kg", "payload mass at the tip"),
    "Jp": ("kg m^2", "payload rotary inertia about its centre of mass"),
    "xi": ("-", "modal damping ratio"),
    "tau_s": ("N m", "static friction (stiction) torque"),
    "tau_c": ("N m", "Coulomb friction torque"),
    "d": ("rad/s", "Karnopp velocity dead zone"),
    "tau_max": ("N m", "drive torque limit kt * I_cont"),
    "D1": ("m", "beam clamp radius on the fork (offset of the beam root from the axis)"),
    "D2": ("m", "payload centre-of-mass offset beyond the beam tip"),
})

_NONNEGATIVE = {"J0", "Mp", "Jp", "tau_s", "tau_c", "D1", "D2"}
_POSITIVE = {"L", "rho", "E", "I", "d", "tau_max"}


@dataclass(frozen=True)
class ArmParameters:
    """Parameters of the single-link flexible arm (SI units, see :data:`FIELD_UNITS`).

    Validated on construction: lengths, density, stiffness, the dead zone and
    the torque limit must be positive; inertias, masses, friction torques and
    offsets non-negative; ``0 <= xi < 1``; ``tau_c <= tau_s``. The error names
    the field.

    Attributes
    ----------
    name : str
        Name of the set (``"default"``, ``"table_4_11"``, a file name, ...).
    provenance : Mapping[str, str]
        Where each value comes from (thesis table or section, or a file).
    """

    L: float
    rho: float
    E: float
    I: float
    J0: float
    Mp: float
    Jp: float
    xi: float
    tau_s: float
    tau_c: float
    d: float
    tau_max: float
    D1: float
    D2: float
    name: str = "custom"
    provenance: Mapping[str, str] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        for f in FIELD_UNITS:
            v = getattr(self, f)
            checked = real_scalar(f, v, positive=f in _POSITIVE, nonnegative=f in _NONNEGATIVE)
            object.__setattr__(self, f, checked)
        real_scalar("xi", self.xi, low=0.0, high=1.0, high_inclusive=False)
        if self.tau_c > self.tau_s:
            raise ValidationError("tau_c", f"Coulomb friction must not exceed static friction tau_s={self.tau_s}, got {self.tau_c}")
        object.__setattr__(self, "provenance", MappingProxyType(dict(self.provenance)))

    # --- derived quantities -----------------------------------------------------
    @property
    def EI(self) -> float:
        """Flexural rigidity E*I [N m^2]."""
        return self.E * self.I

    @property
    def J(self) -> float:
        """Total inertia about the hub axis, thesis (3.20) [kg m^2].

        ``J = J0 + Jp + rho L^3 / 3 + Mp L^2``; the beam starts on the axis and
        the payload's centre of mass is at the tip (no offsets D1, D2). This is
        the J the control model (3.62) uses.
        """
        return self.J0 + self.Jp + self.rho * self.L**3 / 3.0 + self.Mp * self.L**2

    @property
    def J_with_offsets(self) -> float:
        """Total inertia with the offsets D1, D2 of Section 4.2.2 [kg m^2].

        ``J = J0 + Jp + rho((D1+L)^3 - D1^3)/3 + Mp (D1 + L + D2)^2``: the thesis
        quotes 0.0493 for this. The mode equations (3.36) ignore the offsets.
        """
        a = self.D1 + self.L
        return self.J0 + self.Jp + self.rho * (a**3 - self.D1**3) / 3.0 + self.Mp * (a + self.D2) ** 2

    def replace(self, **changes: Any) -> "ArmParameters":
        """Copy with some fields changed (validated again); provenance marks them."""
        prov = dict(self.provenance)
        for k in changes:
            if k in FIELD_UNITS:
                prov[k] = "overridden"
        name = changes.pop("name", f"{self.name}+modified")
        return replace(self, name=name, provenance=prov, **changes)

    def as_dict(self) -> dict[str, float]:
        """The numeric fields as a plain dict (file order)."""
        return {f: getattr(self, f) for f in FIELD_UNITS}

    def table(self) -> list[tuple[str, float, str, str]]:
        """Rows ``(field, value, unit, provenance)`` for printing."""
        return [(f, getattr(self, f), FIELD_UNITS[f][0], self.provenance.get(f, "")) for f in FIELD_UNITS]


_DEG = math.pi / 180.0

_DEFAULT = ArmParameters(
    L=0.387, rho=0.09, E=6.4081e9, I=2.95e-11, J0=5.7775e-4, Mp=0.163, Jp=1.1606e-4, xi=0.034,
    tau_s=0.065, tau_c=0.0055, d=0.001 * _DEG, tau_max=0.0611 * 3.51, D1=0.1065, D2=0.0321,
    name="default",
    provenance={
        "L": "Table 4.1", "rho": "Table 4.11 (0.0903 = A * rho_link in 4.2.2)", "E": "Table 4.10 / 4.3",
        "I": "Table 4.11 (2.954e-11 in Table 4.1)", "J0": "4.2.1: J_hub 1.41e-6 + J_fork 5.7634e-4 (Tables 4.2-4.5)",
        "Mp": "Table 4.1 (Table 4.11 says 0.155)", "Jp": "4.2.2, Tables 4.6-4.8", "xi": "4.5 (log decrement, motor clamped)",
        "tau_s": "4.6, Table 4.11", "tau_c": "4.6, Table 4.11", "d": "4.6: 0.001 deg/s",
        "tau_max": "2.4: kt 0.0611 N m/A * I_cont 3.51 A", "D1": "Table 4.9", "D2": "Table 4.9",
    },
)

_TABLE_4_11 = ArmParameters(
    L=0.387, rho=0.09, E=6.4081e9, I=2.95e-11, J0=0.0016, Mp=0.155, Jp=1.73e-5, xi=0.034,
    tau_s=0.065, tau_c=0.0055, d=0.001 * _DEG, tau_max=0.214, D1=0.1065, D2=0.0321,
    name="table_4_11",
    provenance={**{k: "Table 4.11" for k in ("L", "rho", "E", "I", "J0", "Mp", "Jp", "xi", "tau_s", "tau_c", "tau_max")},
                "d": "4.6: 0.001 deg/s", "D1": "Table 4.9", "D2": "Table 4.9"},
)

PARAMETER_SETS: Mapping[str, ArmParameters] = MappingProxyType({
    "default": _DEFAULT,
    "section_4_2": replace(_DEFAULT, name="section_4_2"),
    "table_4_11": _TABLE_4_11,
})


def get_parameters(name: str = "default") -> ArmParameters:
    """Return a named parameter set (``default``, ``section_4_2`` or ``table_4_11``)."""
    try:
        return PARAMETER_SETS[name]
    except KeyError:
        raise ValidationError("params", f"unknown parameter set {name!r}; expected one of {sorted(PARAMETER_SETS)} or a .toml/.json file") from None


def _from_mapping(data: Mapping[str, Any], source: str) -> ArmParameters:
    data = dict(data)
    if "parameters" in data and isinstance(data["parameters"], Mapping):
        extra = set(data) - {"parameters", "base", "name"}
        if extra:
            raise ValidationError(sorted(extra)[0], f"unknown key in {source}; expected 'base', 'name' and a [parameters] table")
        body = dict(data["parameters"])
        base_name = data.get("base")
        name = data.get("name")
    else:
        base_name = data.pop("base", None)
        name = data.pop("name", None)
        body = data
    unknown = sorted(set(body) - set(FIELD_UNITS))
    if unknown:
        raise ValidationError(unknown[0], f"unknown parameter in {source}; expected one of {list(FIELD_UNITS)}")
    if base_name is not None:
        if not isinstance(base_name, str):
            raise ValidationError("base", f"expected the name of a parameter set, got {base_name!r}")
        base = get_parameters(base_name)
        values = base.as_dict()
        prov = dict(base.provenance)
    else:
        missing = [f for f in FIELD_UNITS if f not in body]
        if missing:
            raise ValidationError(missing[0], f"missing in {source} (and no 'base' set given); required fields: {list(FIELD_UNITS)}")
        values, prov = {}, {}
    for k, v in body.items():
        values[k] = v
        prov[k] = source
    if name is not None and not isinstance(name, str):
        raise ValidationError("name", f"expected a string, got {name!r}")
    return ArmParameters(**values, name=name or Path(source).stem, provenance=prov)


def load_parameters(path: str | Path) -> ArmParameters:
    """Read a parameter set from a TOML or JSON file.

    The file holds the fields of :class:`ArmParameters` in SI units, either at
    top level or under a ``[parameters]`` table; an optional ``base = "default"``
    takes the unspecified fields from a named set (without it every field is
    required); an optional ``name`` labels the set. Unknown keys, missing
    fields and invalid values raise :class:`~smpc.errors.ValidationError`
    naming the field.
    """
    p = Path(path)
    if not p.is_file():
        raise ValidationError("params", f"no such parameter file: {p}")
    text = p.read_text(encoding="utf-8")
    try:
        if p.suffix.lower() == ".toml":
            data = tomllib.loads(text)
        elif p.suffix.lower() == ".json":
            data = json.loads(text)
        else:
            raise ValidationError("params", f"expected a .toml or .json file, got {p.name}")
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as exc:
        raise ValidationError("params", f"cannot parse {p.name}: {exc}") from exc
    if not isinstance(data, Mapping):
        raise ValidationError("params", f"{p.name} must hold a table/object of parameters")
    return _from_mapping(data, str(p))


def resolve_parameters(spec: str | Path | ArmParameters | None) -> ArmParameters:
    """A named set, a file path or an :class:`ArmParameters` (``None`` = default)."""
    if spec is None:
        return get_parameters("default")
    if isinstance(spec, ArmParameters):
        return spec
    s = str(spec)
    if s in PARAMETER_SETS:
        return PARAMETER_SETS[s]
    if s.lower().endswith((".toml", ".json")):
        return load_parameters(s)
    return get_parameters(s)
