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


def test_simulate_is_the_function_and_the_old_module_path_still_imports():
    # the module is smpc.simulation; smpc.simulate is the function whatever was imported first,
    # and the documented `from smpc.simulate import ...` still works, with a DeprecationWarning
    importlib.import_module("smpc.simulation")
    importlib.import_module("smpc.simulate")
    assert callable(smpc.simulate) and smpc.simulate.__module__ == "smpc.simulation"
    with pytest.warns(DeprecationWarning, match="smpc.simulation"):
        from smpc.simulate import LinearPlant
    assert LinearPlant is sys.modules["smpc.simulation"].LinearPlant
    assert smpc.simulate is sys.modules["smpc.simulation"].simulate


def test_all_is_a_literal_equal_to_the_lazy_map_and_the_type_checking_block():
    # type checkers and IDEs read __all__ and the `if TYPE_CHECKING:` imports statically; both must
    # name exactly what __getattr__ resolves, each from the module _LAZY maps it to
    import ast
    tree = ast.parse(Path(smpc.__file__).read_text())
    literal = next(ast.literal_eval(n.value) for n in tree.body
                   if isinstance(n, ast.Assign) and getattr(n.targets[0], "id", "") == "__all__")
    assert literal == smpc.__all__ == ["SMPCError", "ValidationError", *smpc._LAZY]
    block = next(n for n in tree.body if isinstance(n, ast.If) and getattr(n.test, "id", "") == "TYPE_CHECKING")
    static = {a.name: imp.module for imp in block.body if isinstance(imp, ast.ImportFrom) for a in imp.names}
    assert static == smpc._LAZY


def test_package_is_marked_typed():
    # PEP 561: without py.typed, mypy and pyright ignore the annotations of an installed smpc
    assert (ROOT / "smpc" / "py.typed").is_file()


def test_help_lists_the_api():
    # `python -c "import smpc; help(smpc)"` must show the public classes and functions
    out = subprocess.run([sys.executable, "-c", f"import sys; sys.path.insert(0, {str(ROOT)!r}); "
                          "import pydoc, smpc; print(pydoc.render_doc(smpc, renderer=pydoc.plaintext))"],
                         capture_output=True, text=True, check=True, timeout=300).stdout
    api = out[out.index("\nCLASSES"):out.index("\nDATA")]  # pydoc's sections of the members it documents
    for name in ("class StochasticMPC", "class LTISystem", "    simulate(", "    run_study(", "    diagnose("):
        assert name in api, name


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
