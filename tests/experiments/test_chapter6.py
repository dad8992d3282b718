"""The flagship study on a short configuration: JSON interface, resumability, findings' structure."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from experiments.chapter6 import Chapter6Config, run_chapter6
from paper_figs.chapter6 import make_chapter6

CFG = Chapter6Config(duration_s=0.3)  # 15 steps


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("ch6")
    doc = make_chapter6(out, out / "s.json", runs=2, seed=3, cfg=CFG, workers=1, progress=False)
    return out, doc


def test_json_interface(study: tuple[Path, dict]) -> None:
    out, doc = study
    on_disk = json.loads((out / "s.json").read_text())
    assert on_disk["runs"] == 2 and on_disk["seed"] == 3
    for c in ("smpc", "nominal"):
        assert set(on_disk["exit_code_counts"][c]) == {str(k) for k in range(7)} | {"failed"}
        assert sum(on_disk["exit_code_counts"][c].values()) == 2 * 15
        m = on_disk["controllers"][c]
        for k in ("max_overshoot_deg", "max_abs_deflection_mm", "deflection_violation_fraction"):
            assert np.isfinite(m[k])
        assert set(m["solve_time_ms"]) == {"median", "p95", "max"}
    assert set(on_disk["exit_code_counts"]["nominal"]) and on_disk["exit_code_counts"]["nominal"]["1"] == 0
    assert len(on_disk["thesis_findings"]) == 4
    for v in on_disk["thesis_findings"].values():
        assert isinstance(v["holds"], bool) and v["evidence"]
    assert on_disk["config"]["duration_s"] == 0.3 and "cvxpy" in on_disk["versions"]
    for f in ("fig6_1_hub_angle.png", "fig6_2_3_torque.png", "fig6_4_deflection.png", "fig6_5_exit_codes.png", "chapter6.md"):
        assert (out / f).stat().st_size > 0


def test_smpc_keeps_its_first_input_bound(study: tuple[Path, dict]) -> None:
    """u(t) is deterministic and bounded by 0.124 except at steps where Algorithm 1 reached code 6
    (the constraint on u(t) removed): the exceedances are at most the code-6 steps."""
    _, doc = study
    assert doc["controllers"]["smpc"]["input_bound_exceeded_steps"] <= doc["exit_code_counts"]["smpc"]["6"]


def test_resume_reuses_finished_runs(study: tuple[Path, dict]) -> None:
    """A rerun of the same configuration loads the stored runs (same arrays) without recomputing."""
    out, _ = study
    rundir = next((out / "runs").iterdir())
    mtimes = {p: p.stat().st_mtime_ns for p in rundir.glob("run_*.npz")}
    again = run_chapter6(CFG, 2, 3, out, workers=1, progress=False)
    assert {p: p.stat().st_mtime_ns for p in rundir.glob("run_*.npz")} == mtimes
    first = dict(np.load(sorted(rundir.glob("run_3_0000.npz"))[0]))
    np.testing.assert_array_equal(again[0]["smpc_x"], first["smpc_x"])


def test_shipped_mc_study_builds_the_sdp_controller_with_its_solver_options() -> None:
    # reason: the chapter6 Monte Carlo study declares Clarabel without equilibration (its measured speed-up) for
    # the levels the structured solver hands over; the factory (the Python twin of the study's compiled kind
    # smpc_sdp_c) must hand the table to P4 (direct Clarabel interface), and a wrong setting must be named
    from experiments.chapter6 import smpc_sdp_controller
    from experiments.studies import get_study
    from smpc.errors import ValidationError
    from smpc.montecarlo.engine import build_plant, resolve_study

    study = get_study("chapter6")
    spec = next(c for c in study.controllers if c.name == "smpc")
    assert spec.kind == "smpc_sdp_c"
    params = spec.param_dict()
    assert params["solver_options"] == {"equilibrate_enable": False}
    model = build_plant(study, resolve_study(study).plant_target)
    ctrl = smpc_sdp_controller(params, model.system, study)
    assert ctrl.problem.interface == "direct"
    assert ctrl.problem.solver_options == {"equilibrate_enable": False}
    assert ctrl.problem.data.formulation == "joint"  # the n x n covariance LMIs (smpc.sdp.p4), 2x faster
    with pytest.raises(ValidationError, match="^solver_options"):
        smpc_sdp_controller({**params, "solver_options": {"equilibrate": False}}, model.system, study)


@pytest.mark.slow
def test_bisection_guided_and_sequential_search_agree_along_the_closed_loop() -> None:
    """Algorithm 1's bisection over the relaxation index, the guided search from the previous sample's answer
    (the flagship's default) and the thesis's sequential loop give the same exit code and probabilities at
    every step of the flagship's closed loop (the first 26 steps of the -90 deg manoeuvre, which pass through
    codes 1, 2 and 3), and the same input to the solver's accuracy; bisection needs no more solves in total
    than the sequential loop."""
    import dataclasses
    import math

    from experiments.chapter6 import build_controllers, discrete_model

    cfg = Chapter6Config()
    ctrl = {s: build_controllers(dataclasses.replace(cfg, relaxation_search=s))["smpc"] for s in ("bisection", "sequential", "guided")}
    sysd = discrete_model(cfg)
    w = np.random.default_rng(np.random.SeedSequence(0).spawn(1)[0]).normal(0.0, math.sqrt(cfg.W), 26)  # run 0, seed 0
    x = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    codes, solves = [], {"bisection": 0, "sequential": 0, "guided": 0}
    for k in range(26):
        r = {s: c.step(x) for s, c in ctrl.items()}
        q = r["sequential"]
        for b in (r["bisection"], r["guided"]):
            assert b.exit_code == q.exit_code, k
            np.testing.assert_array_equal(b.plan.px, q.plan.px)
            np.testing.assert_array_equal(b.plan.pu, q.plan.pu)
            assert abs(float(b.u[0]) - float(q.u[0])) <= 1e-6 * cfg.tau_max * 10  # the same level solved twice
        b = r["bisection"]
        codes.append(b.exit_code)
        for s in solves:
            solves[s] += r[s].info["solves"]
        x = sysd.A @ x + sysd.B[:, 0] * float(b.u[0]) + sysd.F[:, 0] * w[k]
    assert {1, 2, 3} <= set(codes)
    # (the guided search needs more solves on these 26 steps, where the answer moves at most steps, and fewer
    # along the whole manoeuvre: experiments/benchmarks/bench_chapter6_step.py)
    assert solves["bisection"] <= solves["sequential"]


@pytest.mark.slow
def test_the_shipped_mc_study_at_seed_3_finishes_every_run_and_repeats_exactly(tmp_path: Path) -> None:
    """The seed whose first run once died of a Clarabel panic (``smpc mc run chapter6 --seed 3``), here
    2 runs x 20 steps: every run of both controllers finishes, solver faults are counted rather than
    fatal, and a second study from scratch writes the same summary (timings aside) and results."""
    import tomllib

    import experiments.studies as studies
    from smpc.montecarlo import run_study, study_from_dict

    path = Path(studies.__file__).parent / "chapter6.toml"
    data = tomllib.loads(path.read_text())
    data.update(runs=2, seed=3, duration=0.4)
    study = study_from_dict(data, base_dir=path.parent)
    a = run_study(study, tmp_path / "a", runner="serial", progress=False)
    b = run_study(study, tmp_path / "b", runner="serial", progress=False)
    for s in (a.summary, b.summary):
        assert s["failed_runs"] == {"smpc": [], "nominal": []}
        assert s["solver_faults"]["smpc"]["runs_finished"] == 2 and s["solver_faults"]["nominal"]["runs_failed"] == 0
    strip = lambda s: {k: v for k, v in s.items() if k not in ("solve_time_s", "versions")}  # noqa: E731
    assert strip(a.summary) == strip(b.summary)
    assert a.results_path.read_bytes() == b.results_path.read_bytes()


def test_kept_certificates_change_no_verdict_and_no_plan_along_the_closed_loop() -> None:
    """The structured solver's kept Farkas certificates (StructuredP4.keep_certificates, on by default): along
    the first 40 steps of the flagship's closed loop the controller with them and the one without give the same
    exit codes, the same verdict at every solve and the same input to round-off, while some levels (P3, found
    infeasible step after step) are answered from a kept certificate without a Newton iteration."""
    import math

    from experiments.chapter6 import build_controllers, discrete_model

    cfg = Chapter6Config()
    on, off = build_controllers(cfg)["smpc"], build_controllers(cfg)["smpc"]
    off.problem.primary.structured.keep_certificates = False
    assert on.problem.primary.structured.keep_certificates
    reasons: list[str] = []
    inner = on.problem.primary.structured.solve

    def solve(*a, **k):  # noqa: ANN002, ANN003, ANN202
        res = inner(*a, **k)
        reasons.append(res.reason)
        return res

    on.problem.primary.structured.solve = solve
    sysd = discrete_model(cfg)
    w = np.random.default_rng(np.random.SeedSequence(0).spawn(1)[0]).normal(0.0, math.sqrt(cfg.W), 40)
    x = np.array([math.radians(cfg.theta0_deg), 0.0, 0.0, 0.0])
    for k in range(40):
        a, b = on.step(x), off.step(x)
        assert a.exit_code == b.exit_code and a.info["log"] == b.info["log"], k
        # reason: the kept certificate only replaces the Newton iteration of a level it proves infeasible, which
        # never stores a warm start, so every feasible level starts from the same multipliers: the same plan
        assert abs(float(a.u[0]) - float(b.u[0])) <= 1e-12, k
        x = sysd.A @ x + sysd.B[:, 0] * float(a.u[0]) + sysd.F[:, 0] * w[k]
    assert reasons.count("Farkas certificate (kept)") >= 10, reasons
