"""The stable public API of ``smpc`` (``smpc.__all__``): every export imports, and importing is cheap."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

import smpc

ROOT = Path(__file__).resolve().parents[2]
COMPOSING = ("plants", "experiments", "rt", "paper_figs")


def _fresh(code: str) -> dict:
    """Run ``code`` in a fresh interpreter (the worktree first on the path); it prints JSON."""
    out = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {str(ROOT)!r}); {code}"],
                         capture_output=True, text=True, check=True, timeout=300)
    return json.loads(out.stdout.strip().splitlines()[-1])


@pytest.mark.parametrize("name", smpc.__all__)
def test_each_export_imports_and_is_the_module_object(name):
    # `from smpc import X` must give the very object its defining module holds (no copies, no
    # wrappers), and each export must carry a docstring, since the API reference is built from it.
    obj = getattr(smpc, name)
    module = smpc._LAZY.get(name, "smpc.errors")
    assert obj is getattr(importlib.import_module(module), name)
    assert (obj.__doc__ or "").strip(), f"{name} has no docstring"


def test_all_is_unique_and_dir_lists_it():
    assert len(set(smpc.__all__)) == len(smpc.__all__)  # a duplicate would hide a renamed entry
    assert set(smpc.__all__) <= set(dir(smpc))


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'not_a_name'"):
        smpc.not_a_name  # noqa: B018


def test_simulate_stays_the_function_after_the_submodule_is_imported():
    # importing smpc.simulate binds the module on the package; the property keeps the function
    importlib.import_module("smpc.simulate")
    assert callable(smpc.simulate) and smpc.simulate.__name__ == "simulate"
    from smpc import simulate
    assert simulate is sys.modules["smpc.simulate"].simulate
    with pytest.raises(AttributeError, match="public function"):
        smpc.simulate = lambda: None


def test_import_smpc_is_light():
    # `import smpc` alone must load none of the heavy numerical stacks nor any composing layer:
    # the public names are resolved lazily (PEP 562).
    got = _fresh("import json, smpc; print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    for heavy in ("cvxpy", "jax", "scipy", "matplotlib", *COMPOSING):
        assert heavy not in got, heavy


def test_every_export_loads_no_composing_layer():
    # the layer rule of ARCHITECTURE.md: resolving the whole public API never imports plants,
    # experiments, rt or paper_figs
    got = _fresh("import json, smpc; [getattr(smpc, n) for n in smpc.__all__]; "
                 "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))")
    assert "cvxpy" in got  # sanity: the controllers really were resolved in that interpreter
    for layer in COMPOSING:
        assert layer not in got, layer
