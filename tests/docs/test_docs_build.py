"""The documentation builds with warnings as errors, and its generated pages cover the code.

Needs the ``docs`` extra (``pip install -e '.[docs]'``; ``bash scripts/quickstart.sh test`` installs
it): without it the build test is skipped and says why. The gallery is not executed here
(``-D plot_gallery=0``): ``tests/examples`` runs the same scripts.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

import smpc

ROOT = Path(__file__).resolve().parents[1].parent
DOCS = ROOT / "docs"
MISSING = [m for m in ("sphinx", "numpydoc", "sphinx_gallery", "myst_parser") if importlib.util.find_spec(m) is None]
needs_docs = pytest.mark.skipif(bool(MISSING), reason=f"the docs extra is not installed (missing {', '.join(MISSING)}): "
                                                      "pip install -e '.[docs]'")


@pytest.fixture(scope="module")
def html(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("docs")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]),
           "MPLBACKEND": "Agg"}
    r = subprocess.run([sys.executable, "-m", "sphinx", "-W", "--keep-going", "-q", "-b", "html",
                        "-D", "plot_gallery=0", "-d", str(out / "doctrees"), str(DOCS), str(out / "html")],
                       cwd=ROOT, env=env, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, (r.stdout + r.stderr)[-5000:]
    return out / "html"


@needs_docs
def test_every_page_is_built(html: Path) -> None:
    # reason: -W already fails on a page outside every toctree; this pins the list of pages
    pages = ["index", "getting-started", "concepts/propagation", "concepts/cantelli", "concepts/sdp",
             "concepts/algorithm1", "concepts/iss", "howto/own-plant", "howto/monte-carlo-toml", "howto/rig-udp",
             "howto/sim-to-real-gap", "reference/api", "reference/cli", "reference/formats", "reference/outputs",
             "reference/arm", "reference/internals", "reproduction", "about", "notes/index",
             "auto_examples/index", *(f"auto_examples/{p.stem}" for p in (ROOT / "examples").glob("plot_*.py"))]
    for page in pages:
        assert (html / f"{page}.html").is_file(), page


@needs_docs
def test_api_page_documents_every_export(html: Path) -> None:
    # reason: the API reference must cover smpc.__all__ exactly (an export without its entry is undocumented)
    text = (html / "reference" / "api.html").read_text(encoding="utf-8")
    documented = set(re.findall(r'id="smpc\.([A-Za-z_]\w*)"', text))
    assert documented == set(smpc.__all__), set(smpc.__all__) ^ documented


@needs_docs
def test_cli_page_lists_every_command_of_the_parser(html: Path) -> None:
    # reason: generated from the parser, the page must name each leaf command and each of its options
    sys.path.insert(0, str(DOCS / "_ext"))
    try:
        from cli_reference import leaf_commands, load_parser
    finally:
        sys.path.remove(str(DOCS / "_ext"))
    from smpc_cli import build_parser

    text = (html / "reference" / "cli.html").read_text(encoding="utf-8")
    leaves = list(leaf_commands(build_parser()))
    assert len(leaves) >= 12  # arm info, figs chapter5, study chapter6, mc x3, rt x4, gap x3 today
    for path, parser in leaves:
        assert f"smpc {' '.join(path)}" in text, path
        for action in parser._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            for opt in action.option_strings:
                if opt.startswith("--"):
                    assert opt in text, (path, opt)
    assert load_parser("smpc_cli:build_parser").prog == build_parser().prog


@needs_docs
def test_prose_pages_link_every_api_reference(html: Path) -> None:
    # reason: -W does not flag an unresolved {class}/{func} role (nitpicky is off, because the docstrings name
    # internal modules); in the prose pages every such reference must resolve to the API page. An unresolved
    # one renders as a bare <code class="xref ..."> without the enclosing link.
    prose = ["getting-started", "concepts/propagation", "concepts/cantelli", "concepts/sdp", "concepts/algorithm1",
             "concepts/iss", "howto/own-plant", "howto/monte-carlo-toml", "howto/sim-to-real-gap", "reference/arm",
             "reference/outputs", "reproduction", "about"]
    for page in prose:
        text = (html / f"{page}.html").read_text(encoding="utf-8")
        unresolved = re.findall(r'(?<!">)<code class="xref py[^"]*"><span class="pre">([^<]*)', text)
        assert not unresolved, (page, unresolved)
