"""Benchmark: the compiled QP ladder (C, via ctypes and natively) against DAQP, PIQP and OSQP.

    python -m experiments.benchmarks.bench_rt [--states 500] [--repeats 3] [--seed 0] [--json FILE]

The same as ``smpc rt bench`` (both call :func:`experiments.benchmarks.rt_bench.run_bench`; what is timed and
the reference of ``max_abs_err`` are described there): same QP data and random arm states for
every solver, median / p99 time per state [us], ``max_abs_err`` against a certified exact solve,
exit-code agreement, and the native figure of ``smpc_rt --bench`` on the same states.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from experiments.benchmarks.rt_bench import format_table, run_bench


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print the table and the JSON (and write it to ``--json``)."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--states", type=int, default=500)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--native-solves", type=int, default=20000)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    out = run_bench(a.states, seed=a.seed, repeats=a.repeats, native_solves=a.native_solves,
                    progress=lambda s: print(s, file=sys.stderr))
    print(format_table(out), file=sys.stderr)
    print(json.dumps(out, indent=2))
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
