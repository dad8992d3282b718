"""Rig-log interchange CSV: lossless round trip, sidecar, and refusal of bad files."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from plants.flexible_arm.logs import RigLog, log_from_simulation, read_log, write_log
from plants.flexible_arm.rig import VirtualRig
from smpc.controllers import SolverStatus, StepResult
from smpc.errors import ValidationError
from smpc.simulation import simulate


def _log(n: int = 50, ref: bool = True) -> RigLog:
    rng = np.random.default_rng(3)
    t = 0.03 * np.arange(n)
    return RigLog(t, rng.uniform(-0.2, 0.2, n), rng.uniform(-3, 3, n), rng.uniform(-0.03, 0.03, n),
                  np.full(n, np.pi) if ref else None, {"controller": "test", "seed": 3})


def test_round_trip_is_lossless(tmp_path: Path) -> None:
    log = _log()
    p = write_log(tmp_path / "run.csv", log)
    assert p.read_text().splitlines()[0] == "t,u,theta,w_tip,ref"
    back = read_log(p)
    for name in ("t", "u", "theta", "w_tip", "ref"):
        np.testing.assert_array_equal(getattr(back, name), getattr(log, name))
    assert back.metadata["controller"] == "test" and back.metadata["units"]["theta"] == "rad"
    assert back.Ts == pytest.approx(0.03)
    no_ref = read_log(write_log(tmp_path / "b.csv", _log(ref=False)))
    assert no_ref.ref is None


def test_no_temporary_files_left(tmp_path: Path) -> None:
    write_log(tmp_path / "run.csv", _log())
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.csv", "run.json"]


def _write(tmp_path: Path, text: str, sidecar: dict | None = None) -> Path:
    p = tmp_path / "x.csv"
    p.write_text(text)
    if sidecar is not None:
        (tmp_path / "x.json").write_text(json.dumps(sidecar))
    return p


@pytest.mark.parametrize("text,field,msg", [
    ("time,u,theta,w_tip\n0,0,0,0\n1,0,0,0\n", "header", "expected t,u,theta,w_tip"),
    ("t,u,theta,w_tip,extra\n0,0,0,0,0\n1,0,0,0,0\n", "header", "optional ref"),
    ("t,u,theta,w_tip\n0,0,0,0\n0.1,0,abc,0\n", "theta", "not a number"),
    ("t,u,theta,w_tip\n0,0,0,0\n0.1,0,nan,0\n", "theta", "non-finite"),
    ("t,u,theta,w_tip\n0,0,0,0\n0.1,0,0,0\n0.3,0,0,0\n", "t", "not uniform"),
    ("t,u,theta,w_tip\n0,0,0,0\n0.1,0,0,0\n0.1,0,0,0\n", "t", "strictly increasing"),
    ("t,u,theta,w_tip\n0,0,0,12\n0.1,0,0,0\n", "w_tip", "mm given"),
    ("t,u,theta,w_tip\n0,0,180,0\n0.1,0,0,0\n", "theta", "degrees given"),
    ("t,u,theta,w_tip\n0,0,0,0\n0.1,0,0\n", "row", "has 3 fields"),
    ("t,u,theta,w_tip\n0,0,0,0\n", "t", "at least 2 samples"),
])
def test_bad_files_are_refused(tmp_path: Path, text: str, field: str, msg: str) -> None:
    with pytest.raises(ValidationError, match=rf"^{field}: .*{msg}"):
        read_log(_write(tmp_path, text))


def test_sidecar_must_agree(tmp_path: Path) -> None:
    body = "t,u,theta,w_tip\n0,0,0,0\n0.1,0,0,0\n0.2,0,0,0\n"
    with pytest.raises(ValidationError, match="^Ts: sidecar says 0.03"):
        read_log(_write(tmp_path, body, {"Ts": 0.03}))
    with pytest.raises(ValidationError, match="^theta: sidecar declares unit 'deg'"):
        read_log(_write(tmp_path, body, {"units": {"theta": "deg"}}))


class _Const:
    Ts = 0.01
    n_inputs = 1

    def reset(self) -> None: ...

    def step(self, x, ref=None):  # noqa: ANN001, ANN201
        return StepResult(np.array([0.02]), SolverStatus.NOT_APPLICABLE)


def test_from_simulation(tmp_path: Path) -> None:
    res = simulate(VirtualRig(), _Const(), duration=0.5, reference=[1.0, 0.0, 0.0, 0.0], feedback="measurement")
    log = log_from_simulation(res, metadata={"controller": "const"})
    assert len(log) == 50 and log.Ts == pytest.approx(0.01)
    np.testing.assert_array_equal(log.u, 0.02)
    np.testing.assert_array_equal(log.ref, 1.0)
    back = read_log(write_log(tmp_path / "sim.csv", log))
    np.testing.assert_array_equal(back.theta, res.y_meas[:, 0])
