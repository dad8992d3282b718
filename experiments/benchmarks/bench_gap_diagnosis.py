"""A whole gap diagnosis per case, on one core: wall and process-CPU seconds, seconds per stage, the verdict (issue 24).

    python -m experiments.benchmarks.bench_gap_diagnosis [--cases friction,backlash,time_delay,none | library]
        [--baseline REF_OR_JSON] [--repo GIT_DIR] [--save FILE.json] [--profile CASE]

The cases come from the independent generator (:func:`experiments.gap_independent.independent_logs`: its own
arm, integrator, sensors and effect forms, a 200 Hz PD loop with a chirp dither) at the issue's size, 30 s of
training logs (``pd_steps_up`` and ``pd_steps_large``, 15 s each) and 20 s held out (``pd_hold_a`` and
``pd_hold_b``, 10 s each); :data:`CASES` lists them (each an effect, its magnitude and a seed of the
benchmark). The logs are generated once in this process; each diagnosis runs in a fresh process (the
diagnosis's own caches start empty) with ``OMP/OPENBLAS/MKL/NUMBA`` threads set to 1, after a warm-up that
compiles or loads the numba kernels (a diagnosis of the first 2 s of the same logs with every candidate
fitted), and reports ``time.process_time()`` (the CPU the diagnosis used) beside the wall time. The machine
the benchmark was written on is shared by other sessions (load 3-6 on 2 cores), so wall times are inflated
by waiting for a core: compare CPU seconds. The per-stage seconds are the diagnosis's own
(:attr:`smpc.gap.results.GapDiagnosis.stage_seconds`, wall clock).

``--baseline`` names a git revision (its files exported by ``git archive`` into a temporary directory and run from there) or the JSON a
previous ``--save`` wrote. With a revision, the baseline and this tree diagnose each case in turn, in
alternating order (the machine's load drifts), and the table gives the CPU ratio this / baseline per case
and whether the verdict, the accepted effects and the class of the reason (its text without numbers) are
unchanged, with the largest change of any candidate's held-out gap (relative) and shrink (absolute).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import re
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]

#: Training and held-out log lengths [s] per experiment: 30 s + 20 s at 200 Hz.
DURATIONS_S = {"pd_steps_up": 15.0, "pd_steps_large": 15.0, "pd_hold_a": 10.0, "pd_hold_b": 10.0}

#: name -> (effect, magnitude index of INDEPENDENT_MAGNITUDES or a form of INDEPENDENT_FORMS, seed); the seeds
#: are the independent benchmark's (``ind:friction/m1/s1`` is seed 8001, ``ind:none/s1`` 9500).
CASES: dict[str, tuple[str | None, int | str | None, int]] = {
    "friction": ("friction", 1, 8001),
    "backlash": ("backlash", 0, 7001),
    "time_delay": ("time_delay", 0, 7001),
    "none": (None, None, 9500),
    "lugre": ("friction", "lugre", 8101),
    "torque_gain": ("torque_gain", 1, 8002),
    "torque_gain_m0": ("torque_gain", 0, 7001),
    "stiffness_softening": ("stiffness_softening", 0, 7001),
    "payload_mismatch": ("payload_mismatch", 0, 7001),
    "second_mode": ("second_mode", 0, 7001),
    "sensor_nonlinearity": ("sensor_nonlinearity", 0, 7001),
    "sensor_offset": ("sensor_offset", 0, 7001),
}
DEFAULT_CASES = ("friction", "backlash", "time_delay", "none")
#: ``--cases library``: every effect of the independent generator once (``ind:<effect>/m0/s1``'s seed, friction
#: at m1 as in the default cases) and the no-effect log: the median over the library's effects, two of whose nine
#: are nonsmooth (friction, backlash), where the default four cases hold two nonsmooth ones of three effects.
LIBRARY_CASES = ("friction", "backlash", "time_delay", "torque_gain_m0", "stiffness_softening", "payload_mismatch",
                 "second_mode", "sensor_nonlinearity", "sensor_offset", "none")

#: The diagnosis in its own process (written to a file and run with the tree to measure on PYTHONPATH, so a
#: baseline revision needs nothing of this module).
WORKER = r'''
import json, pickle, sys, time
from smpc.gap import GapConfig, diagnose
from smpc.gap.data import GapData
from plants.flexible_arm.gap_effects import ArmCandidateLibrary

def head(d, k):
    return GapData(d.name, d.t[:k], d.u[:k], d.y[:k], d.output_names, dict(d.metadata), d.valid[:k])

train, test = pickle.load(open(sys.argv[1], "rb"))
diagnose([head(d, 400) for d in train], [head(d, 400) for d in test], ArmCandidateLibrary(),
         GapConfig(rank_without_gap=True))  # warm-up: every kernel compiled or loaded from numba's cache
prof = None
if len(sys.argv) > 3:
    import cProfile
    prof = cProfile.Profile(time.process_time)
    prof.enable()
c0, w0 = time.process_time(), time.perf_counter()
d = diagnose(train, test, ArmCandidateLibrary(), GapConfig())
cpu, wall = time.process_time() - c0, time.perf_counter() - w0
if prof is not None:
    prof.disable()
    prof.dump_stats(sys.argv[3])
json.dump({"cpu_s": cpu, "wall_s": wall, "verdict": d.verdict, "accepted": list(d.accepted), "reason": d.reason,
           "stages": dict(d.stage_seconds), "gap_before": d.gap_before,
           "ranking": [[r.effect, r.gap_after, r.shrink] for r in d.ranking]}, open(sys.argv[2], "w"))
'''


def _logs(name: str) -> tuple[list[Any], list[Any]]:
    from experiments.gap_independent import INDEPENDENT_FORMS, INDEPENDENT_MAGNITUDES, independent_logs

    effect, mag, seed = CASES[name]
    if effect is None:
        params: dict[str, Any] = {}
    elif isinstance(mag, str):
        params = dict(INDEPENDENT_FORMS[effect][mag])
    else:
        params = dict(INDEPENDENT_MAGNITUDES[effect][int(mag or 0)])
    train, test, _ = independent_logs(effect, params, seed, durations=DURATIONS_S)
    return train, test


def _run(tree: Path, logs: Path, work: Path, tag: str, profile: Path | None = None) -> dict[str, Any]:
    """One diagnosis of the pickled ``logs`` with ``tree``'s code, in a fresh one-thread process."""
    script, out = work / "worker.py", work / f"{tag}.json"
    script.write_text(WORKER)
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "NUMBA_NUM_THREADS": "1", "JAX_PLATFORMS": "cpu"}
    cmd = [sys.executable, str(script), str(logs), str(out)] + ([str(profile)] if profile is not None else [])
    subprocess.run(cmd, cwd=tree, env=env, check=True)
    res: dict[str, Any] = json.loads(out.read_text())
    return res


def reason_class(reason: str) -> str:
    """The reason without its numbers (what must not change when only the fits' numbers move)."""
    return re.sub(r"[-+]?\d+(\.\d+)?(e[-+]?\d+)?", "#", reason)


def compare(new: dict[str, Any], base: dict[str, Any]) -> dict[str, Any]:
    """Same verdict, accepted effects and reason class; the largest change of a candidate's gap and shrink."""
    b_rank = {e: (g, s) for e, g, s in base["ranking"]}
    dg = ds = 0.0
    for e, g, s in new["ranking"]:
        if e in b_rank:
            g0, s0 = b_rank[e]
            dg = max(dg, abs(g - g0) / max(abs(g0), 1e-300))
            ds = max(ds, abs(s - s0))
    same = (new["verdict"] == base["verdict"] and new["accepted"] == base["accepted"]
            and reason_class(new["reason"]) == reason_class(base["reason"]))
    return {"same": same, "cpu_ratio": new["cpu_s"] / base["cpu_s"], "max_rel_gap_change": dg, "max_shrink_change": ds}


def _baseline_tree(ref: str, work: Path, repo: Path) -> Path:
    """The files of revision ``ref`` of ``repo`` (``git archive``) in ``work/baseline``: no worktree is registered."""
    wt = work / "baseline"
    wt.mkdir()
    arch = subprocess.run(["git", "archive", "--format=tar", ref], cwd=repo, check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(wt)], input=arch, check=True)
    return wt


def _line(name: str, r: dict[str, Any], tag: str) -> str:
    st = " ".join(f"{k} {v:.1f}" for k, v in r["stages"].items())
    return (f"{name:12s} {tag:8s} cpu {r['cpu_s']:7.1f} s  wall {r['wall_s']:7.1f} s  verdict {r['verdict']:<14s} "
            f"accepted {','.join(r['accepted']) or '-':<20s} stages [{st}]")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default=",".join(DEFAULT_CASES),
                    help=f"comma-separated, of {sorted(CASES)}, or 'library' (each effect once: {', '.join(LIBRARY_CASES)})")
    ap.add_argument("--baseline", default=None, help="a git revision, or a JSON written by --save")
    ap.add_argument("--repo", default=str(ROOT), help="git repository of the --baseline revision (default: this tree; "
                    "for running a snapshot of this tree, exported where edits cannot reach it)")
    ap.add_argument("--save", default=None, help="write this tree's results as JSON")
    ap.add_argument("--profile", default=None, help="case to profile (cProfile, CPU clock) into bench_gap_<case>.prof")
    a = ap.parse_args()
    names = list(LIBRARY_CASES) if a.cases == "library" else [c for c in a.cases.split(",") if c]
    for c in names:
        if c not in CASES:
            ap.error(f"--cases: unknown case {c!r}; expected some of {sorted(CASES)}")
    base_json: dict[str, Any] | None = None
    load_start = os.getloadavg()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        base_tree = None
        if a.baseline is not None and a.baseline.endswith(".json"):
            base_json = json.loads(Path(a.baseline).read_text())["cases"]
        elif a.baseline is not None:
            base_tree = _baseline_tree(a.baseline, work, Path(a.repo))
        results: dict[str, Any] = {}
        for i, name in enumerate(names):
            logs = work / f"{name}.pkl"
            with open(logs, "wb") as f:
                pickle.dump(_logs(name), f)
            prof = ROOT / f"bench_gap_{name}.prof" if a.profile == name else None
            order = ["this", "baseline"] if i % 2 == 0 else ["baseline", "this"]
            got: dict[str, Any] = {}
            for tag in order:
                if tag == "this":
                    got[tag] = _run(ROOT, logs, work, f"{name}-this", prof)
                elif base_tree is not None:
                    got[tag] = _run(base_tree, logs, work, f"{name}-base")
                elif base_json is not None and name in base_json:
                    got[tag] = base_json[name]
            results[name] = got["this"]
            print(_line(name, got["this"], "this"), flush=True)
            if "baseline" in got:
                cmp = compare(got["this"], got["baseline"])
                results[name]["vs_baseline"] = {**cmp, "baseline_cpu_s": got["baseline"]["cpu_s"]}
                print(_line(name, got["baseline"], "baseline"))
                print(f"{'':12s} ratio this/baseline CPU {cmp['cpu_ratio']:.3f}; verdict, accepted, reason class "
                      f"{'unchanged' if cmp['same'] else 'CHANGED'}; largest change: gap_after "
                      f"{100 * cmp['max_rel_gap_change']:.3g} %, shrink {cmp['max_shrink_change']:.3g}", flush=True)
    cpus = [r["cpu_s"] for r in results.values()]
    print(f"CPU seconds per diagnosis (this tree): median {statistics.median(cpus):.1f}, max {max(cpus):.1f} "
          f"(target: median <= 30, max <= 90); wall times are inflated where the machine is shared")
    ratios = [r["vs_baseline"]["cpu_ratio"] for r in results.values() if "vs_baseline" in r]
    gm: float | None = None
    if ratios:
        gm = math.exp(statistics.mean(math.log(x) for x in ratios))
        print(f"CPU ratio this/baseline: geometric mean {gm:.3f} over {len(ratios)} case(s)")
    if a.save:
        _save(Path(a.save), results, a, load_start, gm)


def _save(path: Path, results: dict[str, Any], a: argparse.Namespace, load_start: tuple[float, float, float],
          gm: float | None) -> None:
    """The results with what produced them (command, commit, baseline, load, versions, the cases' definitions,
    the diagnosis's configuration), written whole or not at all."""
    import dataclasses

    from experiments.versions import versions
    from smpc.gap import GapConfig

    def git(*args: str) -> str:
        out = subprocess.run(["git", "-C", str(ROOT), *args], capture_output=True, text=True)
        return out.stdout.strip() if out.returncode == 0 else "unknown"

    cpus = [r["cpu_s"] for r in results.values()]
    dirty = git("status", "--porcelain", "--untracked-files=no")
    doc = {"command": " ".join(["python -m experiments.benchmarks.bench_gap_diagnosis", *sys.argv[1:]]),
           "commit": git("rev-parse", "--short", "HEAD") + (" (with uncommitted changes)" if dirty else ""),
           "baseline": a.baseline, "load_average": {"start": list(load_start), "end": list(os.getloadavg())},
           "versions": versions(), "gap_config": dataclasses.asdict(GapConfig()), "durations_s": DURATIONS_S,
           "case_definitions": {n: list(CASES[n]) for n in results},
           "summary": {"median_cpu_s": statistics.median(cpus), "max_cpu_s": max(cpus), "cpu_ratio_geomean": gm},
           "cases": results}
    tmp = path.with_name(path.name + ".part")
    tmp.write_text(json.dumps(doc, indent=1))
    os.replace(tmp, path)


if __name__ == "__main__":
    main()
