"""The house rules of ARCHITECTURE.md, read off the source by an AST scan (issue 27).

- no import cycle between modules (inside packages too): an import of ``a.b.c`` runs the ``__init__`` of
  ``a`` and ``a.b``, so those count as edges; imports under ``if TYPE_CHECKING:`` count too (a type-only
  import back is still a tangle for a reader, and for a type checker);
- no cross-module import of an underscore name (a module's private names are its own);
- no function longer than 100 lines (its docstring not counted);
- no source file longer than 600 lines.

Where the code does not meet a rule yet, the offenders are listed here by name (``KNOWN_*``): a new
offender fails, and so does a listed one that is gone, so that the lists only shrink.
"""

from __future__ import annotations

import ast
from collections import defaultdict
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("smpc", "plants", "rt", "experiments", "paper_figs", "smpc_cli")
MAX_FUNCTION_LINES = 100
MAX_FILE_LINES = 600

#: import cycles not yet broken (each a sorted tuple of module names)
KNOWN_CYCLES: set[tuple[str, ...]] = set()
#: files over MAX_FILE_LINES not yet split by role
KNOWN_LONG_FILES: set[str] = set()
#: importing module -> the private names it still imports from other modules
KNOWN_PRIVATE_IMPORTS: dict[str, set[str]] = {}


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = list(path.relative_to(ROOT).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
            out[".".join(parts)] = path
    return out


MODULES = _modules()


def _imports(path: Path, module: str) -> list[tuple[str, list[str]]]:
    """``(target module, names taken from it)`` for every import, under ``if TYPE_CHECKING:`` too."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[tuple[str, list[str]]] = []

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.Import):
                found.extend((a.name, []) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                base = package.split(".")[: len(package.split(".")) - child.level + 1] if child.level else []
                target = ".".join(base + ([child.module] if child.module else []))
                names = [a.name for a in child.names]
                subs = [n for n in names if f"{target}.{n}" in MODULES]  # `from pkg import submodule`
                rest = [n for n in names if n not in subs]
                if rest or not subs:  # the package's own names (its __init__ runs as a parent of the submodules)
                    found.append((target, rest))
                found.extend((f"{target}.{n}", []) for n in subs)
            visit(child)

    visit(ast.parse(path.read_text(encoding="utf-8")))
    return found


def _project_module(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _import_graph() -> tuple[dict[str, set[str]], dict[str, set[str]]]:
    graph: dict[str, set[str]] = defaultdict(set)
    private: dict[str, set[str]] = defaultdict(set)
    for module, path in MODULES.items():
        for target, names in _imports(path, module):
            t = _project_module(target)
            if t is None or t == module:
                continue
            # the target, and the packages above it that the import initialises (not the importer's own)
            parts = t.split(".")
            parents = (".".join(parts[:i]) for i in range(1, len(parts)))
            graph[module].add(t)
            graph[module].update(p for p in parents if p in MODULES and not module.startswith(p + "."))
            private[module].update(f"{t}.{n}" for n in names if n.startswith("_") and not n.startswith("__"))
    return graph, {m: s for m, s in private.items() if s}


def _cycles(graph: dict[str, set[str]]) -> set[tuple[str, ...]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: set[tuple[str, ...]] = set()
    for root in MODULES:
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, it = work[-1]
            w = next(it, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = []
                while True:
                    u = stack.pop()
                    on_stack.discard(u)
                    comp.append(u)
                    if u == v:
                        break
                if len(comp) > 1:
                    out.add(tuple(sorted(comp)))
    return out


def test_the_scan_sees_the_code() -> None:
    # reason: a scan that finds no modules or no imports would pass every rule below
    graph, _ = _import_graph()
    assert len(MODULES) > 140
    assert "smpc.errors" in graph["smpc.validation"]
    assert "smpc" in graph["smpc.lqr"] or "smpc.validation" in graph["smpc.lqr"]


def test_no_new_import_cycle() -> None:
    cycles = _cycles(_import_graph()[0])
    assert cycles - KNOWN_CYCLES == set(), "new import cycle(s)"
    assert KNOWN_CYCLES - cycles == set(), "a known cycle is gone: remove it from KNOWN_CYCLES"


def test_no_new_cross_module_private_import() -> None:
    _, private = _import_graph()
    new = {m: s - KNOWN_PRIVATE_IMPORTS.get(m, set()) for m, s in private.items()}
    assert {m: s for m, s in new.items() if s} == {}, "import the public name, or make it public"
    gone = {m: s - private.get(m, set()) for m, s in KNOWN_PRIVATE_IMPORTS.items()}
    assert {m: s for m, s in gone.items() if s} == {}, "gone: remove it from KNOWN_PRIVATE_IMPORTS"


def test_functions_fit_on_a_screen() -> None:
    long = []
    for path in MODULES.values():
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                doc = node.body[0]
                if isinstance(doc, ast.Expr) and isinstance(doc.value, ast.Constant) and isinstance(doc.value.value, str):
                    n -= doc.end_lineno - doc.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(ROOT)}:{node.lineno} {node.name} ({n} lines)")
    assert long == []


def test_files_stay_short() -> None:
    long = {str(p.relative_to(ROOT)) for p in MODULES.values()
            if len(p.read_text(encoding="utf-8").splitlines()) > MAX_FILE_LINES}
    assert long - KNOWN_LONG_FILES == set(), "split the new long file(s) by role"
    assert KNOWN_LONG_FILES - long == set(), "now short: remove it from KNOWN_LONG_FILES"
