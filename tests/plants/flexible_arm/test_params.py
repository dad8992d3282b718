"""Parameter sets, derived inertias, validation and file loading."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from plants.flexible_arm.params import FIELD_UNITS, ArmParameters, get_parameters, load_parameters, resolve_parameters
from smpc.errors import ValidationError


def test_default_set_values(default_params: ArmParameters) -> None:
    p = default_params
    assert (p.L, p.rho, p.E, p.I) == (0.387, 0.09, 6.4081e9, 2.95e-11)
    assert p.J0 == pytest.approx(1.41e-6 + 5.7634e-4, rel=1e-12)  # J_hub + J_fork, 4.2.1
    assert p.Mp == 0.163 and p.Jp == 1.1606e-4
    assert p.tau_max == pytest.approx(0.214, abs=5e-4)  # kt * I_cont = 0.2145, Section 2.4
    assert set(p.provenance) == set(FIELD_UNITS)


def test_J_320_and_with_offsets(default_params: ArmParameters) -> None:
    """(3.20) gives 0.026845 (REFERENCE.md); with the offsets D1, D2 the thesis quotes 0.0493 (4.2.2)."""
    assert default_params.J == pytest.approx(0.026845, rel=1e-4)
    # 4.2.2 uses rho = 0.0903; with the default 0.09 the value moves by 0.01 %
    assert default_params.J_with_offsets == pytest.approx(0.0493, rel=5e-3)
    assert default_params.replace(rho=0.0903).J_with_offsets == pytest.approx(0.0493, rel=5e-3)


def test_table_4_11_as_printed() -> None:
    p = get_parameters("table_4_11")
    assert (p.J0, p.Jp, p.Mp, p.tau_max) == (0.0016, 1.73e-5, 0.155, 0.214)


@pytest.mark.parametrize("field,value,msg", [
    ("Mp", -0.1, "must be >= 0"),
    ("L", 0.0, "must be > 0"),
    ("E", -1.0, "must be > 0"),
    ("J0", float("nan"), "finite"),
    ("xi", 1.0, "must be < 1"),
    ("I", "big", "expected a real number"),
    ("rho", True, "expected a real number"),
])
def test_invalid_values_name_the_field(default_params: ArmParameters, field: str, value: object, msg: str) -> None:
    with pytest.raises(ValidationError, match=rf"^{field}: .*{msg}") as ei:
        default_params.replace(**{field: value})
    assert ei.value.field == field


def test_coulomb_above_static_is_refused(default_params: ArmParameters) -> None:
    with pytest.raises(ValidationError, match="^tau_c"):
        default_params.replace(tau_c=0.1)


def test_unknown_named_set() -> None:
    with pytest.raises(ValidationError, match="unknown parameter set 'nope'"):
        get_parameters("nope")


def test_toml_file_with_base(tmp_path: Path) -> None:
    f = tmp_path / "heavy.toml"
    f.write_text('base = "default"\nname = "heavy payload"\n[parameters]\nMp = 0.3\nJp = 2e-4\n')
    p = load_parameters(f)
    assert p.Mp == 0.3 and p.Jp == 2e-4 and p.L == 0.387
    assert p.name == "heavy payload"
    assert p.provenance["Mp"] == str(f) and p.provenance["L"] == "Table 4.1"


def test_json_file_complete(tmp_path: Path, default_params: ArmParameters) -> None:
    f = tmp_path / "p.json"
    f.write_text(json.dumps(default_params.as_dict()))
    p = load_parameters(f)
    assert p.as_dict() == default_params.as_dict()
    assert resolve_parameters(str(f)).as_dict() == default_params.as_dict()


@pytest.mark.parametrize("body,field,msg", [
    ('base = "default"\nMp = -0.2\n', "Mp", "must be >= 0"),
    ('base = "default"\nmass = 0.2\n', "mass", "unknown parameter"),
    ("L = 0.387\n", "rho", "missing"),
    ('base = "default"\nE = "6.4e9"\n', "E", "expected a real number"),
    ('base = 3\n', "base", "expected the name"),
])
def test_bad_files_name_the_field(tmp_path: Path, body: str, field: str, msg: str) -> None:
    f = tmp_path / "bad.toml"
    f.write_text(body)
    with pytest.raises(ValidationError, match=rf"^{field}: .*{msg}"):
        load_parameters(f)


def test_unparseable_and_missing_files(tmp_path: Path) -> None:
    f = tmp_path / "broken.toml"
    f.write_text("L = = 1\n")
    with pytest.raises(ValidationError, match="cannot parse broken.toml"):
        load_parameters(f)
    with pytest.raises(ValidationError, match="no such parameter file"):
        load_parameters(tmp_path / "absent.toml")
    g = tmp_path / "p.yaml"
    g.write_text("L: 1")
    with pytest.raises(ValidationError, match="expected a .toml or .json"):
        load_parameters(g)
