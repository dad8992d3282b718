"""The README is the front page: short, its links resolve, and its example prints what it says."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def test_readme_is_a_front_page_of_at_most_150_lines() -> None:
    assert len(README.splitlines()) <= 150  # the limit; the detail lives in docs/
    assert "bash scripts/quickstart.sh run\nbash scripts/quickstart.sh test" in README  # the Quickstart, unchanged


def test_readme_links_resolve() -> None:
    # reason: every relative link of the front page must reach a file or folder of the repository
    links = [t for t in re.findall(r"\]\(([^)]+)\)", README) if not re.match(r"\w+://", t)]
    assert links
    for target in links:
        assert (ROOT / target.split("#")[0]).exists(), target


def test_readme_example_runs_and_prints_what_the_readme_says() -> None:
    code = README.split("<!-- readme-example -->\n```python\n", 1)[1].split("```\n<!-- /readme-example -->", 1)[0]
    assert len(code.strip().splitlines()) <= 20  # "a 20-line example"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    r = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    # reason: the README quotes these two lines; the seeded run must still produce them (P4 feasible at all
    # 40 steps, the velocity peak 0.364 inside the 0.6 bound)
    assert "exit codes 0-6: [40  0  0  0  0  0  0]" in r.stdout
    vmax = float(re.search(r"max \|velocity\| = ([\d.]+)", r.stdout).group(1))
    assert abs(vmax - 0.364) <= 0.0005
    assert f"max |velocity| = {vmax:.3f}" in README
