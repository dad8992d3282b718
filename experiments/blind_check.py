"""Blind check of ``smpc gap diagnose`` on logs of the FE arm of :mod:`experiments.blind_arm`.

Generates one set of logs per case (two 15 s training logs, two 10.5 s held-out logs, 200 Hz,
closed-loop PD on the measured hub angle with a chirp dither, one effect per case), runs the CLI
on each case in turn (a subprocess, one at a time) and writes a summary JSON::

    python -m experiments.blind_check --out /tmp/gap_blind --summary experiments/studies/gap_blind.json

``--cases a,b`` runs some cases only; ``--resume`` keeps a case's diagnosis JSON when it exists
(the summary is rewritten after every case, so an interrupted run loses nothing finished).
Right verdict: the case's effect id (as the verdict) or, for a no-effect case, ``none``; a wrong
effect is any other effect id named as the verdict or in ``accepted``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from experiments.blind_arm import CASES, EXPERIMENTS, LOOP, case_logs
from experiments.blind_arm.csvlog import write_csv_log

BASE_SEED = 24_1224
EFFECT_IDS = ("friction", "backlash", "time_delay", "torque_gain", "sensor_offset", "sensor_scale",
              "second_mode", "torsional_mode", "stiffness_softening", "payload_mismatch", "cable_spring",
              "sensor_nonlinearity")


def generate(name: str, out: Path) -> list[Path]:
    """Simulate case ``name`` and write its four logs (train1, train2, test1, test2) into ``out/name``."""
    idx = [c[0] for c in CASES].index(name)
    seeds = [BASE_SEED + 10 * idx + j for j in range(len(EXPERIMENTS))]
    logs = case_logs(name, seeds)
    paths = []
    for (role, _), seed, log in zip(EXPERIMENTS, seeds, logs):
        p = out / name / f"{role}.csv"
        side = {"seed": seed, "controller": {"law": "pd", "kp": LOOP.kp, "kd": LOOP.kd,
                                             "deriv_hz": LOOP.deriv_hz}, "generator": "experiments.blind_arm"}
        write_csv_log(p, log, side)
        paths.append(p)
    return paths


def _shrink(res: dict[str, Any]) -> float | None:
    """Held-out shrink of the verdict's row in the diagnosis's ranking (None when there is none)."""
    v = res.get("verdict")
    for row in res.get("ranking") or []:
        if row.get("id") == v or row.get("effect") == v:
            for key in ("shrink", "heldout_shrink", "closure"):
                if isinstance(row.get(key), (int, float)):
                    return float(row[key])
    return None


def judge(expected: str, res: dict[str, Any]) -> dict[str, Any]:
    """Right / wrong-effect flags of one diagnosis against the case's expected verdict."""
    verdict = res.get("verdict")
    accepted = [a if isinstance(a, str) else a.get("id", a.get("effect")) for a in (res.get("accepted") or [])]
    named: set[str] = {str(x) for x in (verdict, *accepted) if x in EFFECT_IDS}
    right = (verdict == expected) if expected == "none" else (expected in named)
    wrong = sorted(named - {expected})
    return {"verdict": verdict, "accepted": accepted, "right": bool(right and not wrong), "wrong_effects": wrong}


def diagnose(paths: list[Path], out_json: Path) -> float:
    """Run the CLI on one case; returns its wall time [s]. The CLI's output goes beside the JSON."""
    cmd = [sys.executable, "-m", "smpc_cli", "gap", "diagnose", str(paths[0]), str(paths[1]),
           "--test", str(paths[2]), "--test", str(paths[3]), "--json", str(out_json)]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True, env=dict(os.environ))
    dt = time.perf_counter() - t0
    out_json.with_suffix(".log").write_text(proc.stdout + proc.stderr, encoding="utf-8")
    if proc.returncode != 0 and not out_json.is_file():
        raise RuntimeError(f"diagnosis failed (rc {proc.returncode}): {proc.stderr[-2000:]}")
    return dt


def _top(res: dict[str, Any], n: int = 3) -> list[dict[str, Any]]:
    rows = []
    for row in (res.get("ranking") or [])[:n]:
        rows.append({k: row[k] for k in row if isinstance(row[k], (str, int, float, bool)) or row[k] is None
                     or k == "params"})
    return rows


def _config() -> dict[str, Any]:
    return {"loop": asdict(LOOP), "experiments": [(r, asdict(e)) for r, e in EXPERIMENTS],
            "cases": [(n, exp, asdict(eff)) for n, exp, eff in CASES], "base_seed": BASE_SEED,
            "python": sys.version.split()[0], "numpy": np.__version__, "platform": platform.platform(),
            "load_average_at_start": os.getloadavg()}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="/tmp/gap_blind", help="folder for the logs and the diagnoses' JSON")
    ap.add_argument("--summary", default="experiments/studies/gap_blind.json")
    ap.add_argument("--cases", default="", help="comma-separated case names (default: all)")
    ap.add_argument("--resume", action="store_true", help="keep a case's diagnosis JSON when it exists")
    ap.add_argument("--table", action="store_true", help="only print the summary's table")
    ap.add_argument("--refresh", action="store_true",
                    help="recompute verdict, shrink and ranking top of the summary's rows from the diagnoses in --out")
    args = ap.parse_args(argv)
    names = [c[0] for c in CASES]
    if args.refresh:
        refresh(Path(args.summary), Path(args.out))
    if args.table or args.refresh:
        print_table(Path(args.summary))
        return 0
    todo = [s for s in args.cases.split(",") if s] or names
    out, summary_path = Path(args.out), Path(args.summary)
    prev: dict[str, Any] = {}
    if summary_path.is_file():
        prev = {r["case"]: r for r in json.loads(summary_path.read_text()).get("results", [])}
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = ""
    for name in todo:
        expected = dict((c[0], c[1]) for c in CASES)[name]
        res_json = out / name / "diagnosis.json"
        if args.resume and res_json.is_file() and name in prev:
            continue
        t0 = time.perf_counter()
        paths = generate(name, out)
        gen_s = time.perf_counter() - t0
        sec = diagnose(paths, res_json)
        res = json.loads(res_json.read_text())
        row = {"case": name, "expected": expected, **judge(expected, res), "shrink": _shrink(res),
               "seconds": round(sec, 1), "generate_seconds": round(gen_s, 1), "reason": res.get("reason"),
               "top": _top(res), "load_average": os.getloadavg()[0]}
        prev[name] = row
        doc = {"description": "blind check of smpc gap diagnose on the FE arm (experiments.blind_arm)",
               "commit": commit, "command": "python -m experiments.blind_check " + " ".join(argv or sys.argv[1:]),
               "configuration": _config(), "results": [prev[n] for n in names if n in prev]}
        summary_path.parent.mkdir(parents=True, exist_ok=True)
        summary_path.write_text(json.dumps(doc, indent=2, default=str) + "\n")
        print(f"{name:18s} expected {expected:17s} verdict {str(row['verdict']):17s} "
              f"accepted {row['accepted']} shrink {row['shrink']} {row['seconds']} s", flush=True)
    print_table(summary_path)
    return 0


def refresh(summary_path: Path, out: Path) -> None:
    """Re-judge the summary's rows from their diagnosis JSONs (seconds and configuration kept)."""
    doc = json.loads(summary_path.read_text())
    for row in doc["results"]:
        res = json.loads((out / row["case"] / "diagnosis.json").read_text())
        row.update(judge(row["expected"], res), shrink=_shrink(res), reason=res.get("reason"), top=_top(res))
    summary_path.write_text(json.dumps(doc, indent=2, default=str) + "\n")


def print_table(summary_path: Path) -> None:
    """Print the summary's table (case, expected, verdict, accepted, shrink, seconds)."""
    doc = json.loads(summary_path.read_text())
    print(f"{'case':18s} {'expected':17s} {'verdict':17s} {'accepted':42s} {'shrink':>7s} {'s':>6s} judged")
    for r in doc["results"]:
        sh = "" if r["shrink"] is None else f"{r['shrink']:.3f}"
        ok = "right" if r["right"] else ("wrong: " + ",".join(r["wrong_effects"])) if r["wrong_effects"] else "miss"
        print(f"{r['case']:18s} {r['expected']:17s} {str(r['verdict']):17s} {','.join(r['accepted']):42s} "
              f"{sh:>7s} {r['seconds']:6.1f} {ok}")


if __name__ == "__main__":
    raise SystemExit(main())
