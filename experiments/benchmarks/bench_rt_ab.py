"""Benchmark: two compiled QP ladders in one process, state by state (an A/B of the C solver).

    python -m experiments.benchmarks.bench_rt_ab [--base REV | --base-bundle DIR]
        [--states 2000] [--seed 0] [--repeats 7] [--json FILE]

``smpc rt bench`` times one bundle against other solvers; on a shared machine whose speed drifts
by up to 2x within minutes, two separate runs cannot show a 5 % change of our own solver. This
benchmark links two bundles into one executable (each bundle's ``problem_data.c``,
``smpc_qp.c`` and ``smpc_ctrl.c`` combined with ``ld -r``, every symbol but its
``smpc_solve_state`` and ``smpc_cert_enable`` made local with ``objcopy``, those two renamed) and
times ``A`` and ``B`` alternately on every state, ``--repeats`` times; a state's time is its
fastest solve. A slow patch of the machine hits both alike, so the ratio is meaningful even when
the absolute figures are not. ``B`` is the working tree's bundle (``smpc rt build`` defaults);
``A`` is the bundle that the git revision ``--base`` builds (default: ``HEAD``) or a bundle
directory ``--base-bundle``. The runtime certificate cache is off in both (a repeated state would
be proved by its own certificate); offline certificates compiled into a bundle stay on.

Printed: median, p90 and p99 over the states [us] for A and B, and the ratios A/B.
Needs gcc, ld and objcopy (binutils), and git for ``--base``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from experiments.benchmarks.rt_bench import sample_states

ROOT = Path(__file__).resolve().parents[2]

_HARNESS = r"""
#include <stdio.h>
#include <stdlib.h>
#include <time.h>
int A_solve(const double *x, void *out); int B_solve(const double *x, void *out);
int A_cert(int on); int B_cert(int on);
static double buf_a[1024], buf_b[1024]; /* larger than smpc_step_t */
static int cmp(const void *a, const void *b) { double x = *(const double *)a, y = *(const double *)b; return (x > y) - (x < y); }
static double now(void) { struct timespec t; clock_gettime(CLOCK_MONOTONIC, &t); return t.tv_sec * 1e9 + t.tv_nsec; }
int main(int argc, char **argv)
{
    int nx = atoi(argv[2]), R = atoi(argv[3]), cap = atoi(argv[4]), n = 0;
    FILE *f = fopen(argv[1], "r");
    double *X = malloc(sizeof(double) * (size_t)cap * (size_t)nx);
    if (!f || !X || nx < 1 || cap < 1) return 2;
    while (n < cap) { int i = 0; for (; i < nx; ++i) if (fscanf(f, "%lf", &X[n * nx + i]) != 1) break; if (i < nx) break; ++n; }
    if (n != cap) return 3; /* every state read */
    double *ta = malloc(sizeof(double) * n), *tb = malloc(sizeof(double) * n);
    A_cert(0); B_cert(0);
    for (int k = 0; k < n; ++k) ta[k] = tb[k] = 1e300;
    for (int r = 0; r < R; ++r) for (int k = 0; k < n; ++k) {
        double t0 = now(); A_solve(X + k * nx, buf_a); double t1 = now(); B_solve(X + k * nx, buf_b); double t2 = now();
        if (t1 - t0 < ta[k]) ta[k] = t1 - t0;
        if (t2 - t1 < tb[k]) tb[k] = t2 - t1;
    }
    qsort(ta, n, sizeof(double), cmp); qsort(tb, n, sizeof(double), cmp);
    int i50 = n / 2, i90 = (int)(0.9 * n), i99 = (int)(0.99 * n);
    printf("{\"A\": {\"median_us\": %.3f, \"p90_us\": %.3f, \"p99_us\": %.3f}, \"B\": {\"median_us\": %.3f, \"p90_us\": %.3f, \"p99_us\": %.3f}}\n",
           ta[i50] / 1e3, ta[i90] / 1e3, ta[i99] / 1e3, tb[i50] / 1e3, tb[i90] / 1e3, tb[i99] / 1e3);
    return 0;
}
"""


def _run(cmd: list[str], cwd: Path | None = None, env: dict[str, str] | None = None) -> str:
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return proc.stdout


def _build(src_root: Path, out: Path) -> None:
    """``smpc rt build`` defaults of the code under ``src_root`` into ``out`` (sources only)."""
    code = ("from pathlib import Path; from rt.build import BuildConfig, build_bundle; "
            f"build_bundle(BuildConfig(), Path({str(out)!r}), compile=False)")
    env = {**os.environ, "PYTHONPATH": str(src_root)}
    _run([sys.executable, "-c", code], cwd=src_root, env=env)


def _object(bundle: Path, tag: str, work: Path) -> Path:
    """The bundle's ladder as one relocatable object exporting only ``{tag}_solve`` / ``{tag}_cert``."""
    objs = []
    for name in ("problem_data", "smpc_qp", "smpc_ctrl"):
        o = work / f"{tag}_{name}.o"
        _run(["gcc", "-O2", "-std=c11", "-D_POSIX_C_SOURCE=200809L", f"-I{bundle}", "-c", str(bundle / f"{name}.c"),
              "-o", str(o)])
        objs.append(str(o))
    combined, final = work / f"{tag}_all.o", work / f"{tag}_ab.o"
    _run(["ld", "-r", "-o", str(combined), *objs])
    _run(["objcopy", f"--redefine-sym=smpc_solve_state={tag}_solve", f"--redefine-sym=smpc_cert_enable={tag}_cert",
          f"--keep-global-symbol={tag}_solve", f"--keep-global-symbol={tag}_cert", str(combined), str(final)])
    return final


def main() -> int:
    """Build both bundles, link them into one harness, time them state by state, print the table."""
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    g = p.add_mutually_exclusive_group()
    g.add_argument("--base", default="HEAD", help="git revision whose bundle is A (default HEAD)")
    g.add_argument("--base-bundle", type=Path, help="a bundle directory as A")
    p.add_argument("--states", type=int, default=2000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--json", type=Path)
    a = p.parse_args()
    for tool in ("gcc", "ld", "objcopy"):
        if shutil.which(tool) is None:
            raise SystemExit(f"bench_rt_ab needs {tool}")
    if a.states < 1 or a.repeats < 1:
        raise SystemExit("--states and --repeats must be positive")
    with tempfile.TemporaryDirectory(prefix="smpc_rt_ab_") as d:
        work = Path(d)
        base_rev = None
        if a.base_bundle is not None:
            base = a.base_bundle.resolve()
        else:
            base_rev = _run(["git", "rev-parse", a.base], cwd=ROOT).strip()
            wt = work / "base_tree"
            _run(["git", "worktree", "add", "--detach", str(wt), base_rev], cwd=ROOT)
            try:
                base = work / "base_bundle"
                _build(wt, base)
            finally:
                _run(["git", "worktree", "remove", "--force", str(wt)], cwd=ROOT)
        head = work / "head_bundle"
        _build(ROOT, head)
        nx = int(re.search(r"#define SMPC_NX (\d+)", (head / "problem_data.h").read_text()).group(1))
        X = sample_states(a.states, a.seed)
        if X.shape[1] != nx:
            raise SystemExit(f"the bundle has {nx} states, the sampler {X.shape[1]}")
        states = work / "states.txt"
        np.savetxt(states, X, fmt="%.17g")
        harness = work / "ab.c"
        harness.write_text(_HARNESS)
        exe = work / "ab"
        _run(["gcc", "-O2", "-o", str(exe), str(harness), str(_object(base, "A", work)), str(_object(head, "B", work)),
              "-lm"])
        res = json.loads(_run([str(exe), str(states), str(nx), str(a.repeats), str(a.states)]).strip().splitlines()[-1])
    res["ratio_A_over_B"] = {k: round(res["A"][k] / res["B"][k], 3) for k in res["A"]}
    res["config"] = {"A": str(a.base_bundle) if a.base_bundle is not None else f"git {base_rev}",
                     "B": "working tree", "states": a.states, "seed": a.seed, "repeats": a.repeats,
                     "what": "smpc_solve_state of each bundle, alternated state by state in one process; a state's "
                             "time is its fastest of the repeats; runtime certificate cache off"}
    print(f"{'':<3} {'median_us':>10} {'p90_us':>10} {'p99_us':>10}")
    for k in ("A", "B"):
        r = res[k]
        print(f"{k:<3} {r['median_us']:>10.2f} {r['p90_us']:>10.2f} {r['p99_us']:>10.2f}")
    q = res["ratio_A_over_B"]
    print(f"{'A/B':<3} {q['median_us']:>10.3f} {q['p90_us']:>10.3f} {q['p99_us']:>10.3f}")
    print(json.dumps(res))
    if a.json:
        a.json.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
