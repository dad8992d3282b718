"""Sphinx configuration of the smpc-arm documentation (built by tests/docs/test_docs_build.py with -W).

Why Sphinx (numpydoc + sphinx-gallery + MyST) rather than mkdocs-material + mkdocstrings: see
docs/about.md. Build by hand: ``python -m sphinx -W -b html docs docs/_build/html`` (runs the
gallery's examples at their small size); the test adds ``-D plot_gallery=0`` because
tests/examples runs the same scripts.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

DOCS = Path(__file__).resolve().parent
ROOT = DOCS.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(DOCS / "_ext"))
os.environ.setdefault("SMPC_EXAMPLE_SIZE", "small")   # the gallery runs each example at its small size
os.environ.setdefault("SMPC_EXAMPLE_OUT", str(DOCS / "_build" / "example_outputs"))
os.environ.setdefault("MPLBACKEND", "Agg")

project = "smpc-arm"
author = "smpc-arm developers"
copyright = "smpc-arm developers, BSD-3-Clause"
release = version = "0.1.0"

extensions = [
    "sphinx.ext.autodoc",
    "sphinx.ext.mathjax",
    "sphinx.ext.intersphinx",
    "numpydoc",
    "myst_parser",
    "sphinx_gallery.gen_gallery",
    "cli_reference",
]
source_suffix = {".rst": "restructuredtext", ".md": "markdown"}
exclude_patterns = ["_build", "auto_examples/*.ipynb", "auto_examples/*.py", "auto_examples/*.zip",
                    "auto_examples/*.json", "auto_examples/*.md5", "auto_examples/*.codeobj.json"]
myst_enable_extensions = ["dollarmath", "colon_fence"]
myst_heading_anchors = 3
suppress_warnings = ["myst.header"]

# API reference: numpy-style docstrings through numpydoc; members are listed on the API page itself
autodoc_typehints = "none"
autodoc_member_order = "bysource"
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False
intersphinx_mapping: dict[str, tuple[str, None]] = {}   # offline builds: no inventories fetched

smpc_cli_parser = "smpc_cli:build_parser"        # the CLI reference is generated from this parser

sphinx_gallery_conf = {
    "examples_dirs": str(ROOT / "examples"),
    "gallery_dirs": "auto_examples",
    "filename_pattern": r"/plot_",
    "ignore_pattern": r"make_gap_logs\.py",
    "download_all_examples": False,
    "remove_config_comments": True,
    "within_subsection_order": "FileNameSortKey",
    "matplotlib_animations": False,
    "reset_modules": ("matplotlib",),
}

html_theme = "alabaster"
html_title = "smpc-arm"
html_static_path: list[str] = []
html_theme_options = {"description": "chance-constrained MPC, a flexible arm as first plant", "page_width": "1100px"}
