"""The layout that docs/architecture.md states, checked on the source: size limits of functions and
classes, the pure numerical core (no I/O, terminal or plotting modules), and the import order.

The scans read src/hexcal as text (``ast``), so they see imports inside functions too, and they
take the package folder as an argument: the last tests plant each kind of violation in a copy of
the package and check that the scans report it.
"""

from __future__ import annotations

import ast
import functools
import re
import shutil
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "src" / "hexcal"
DOC = Path(__file__).resolve().parents[1] / "docs" / "architecture.md"

MAX_FUNCTION_LINES = 80
MAX_CLASS_LINES = 250
#: Functions allowed over the limit, with the reason (docs/architecture.md lists them too): none.
LONG_FUNCTIONS: dict[str, str] = {}
#: The edges: files, terminal, report. Everything else in the package is the numerical core.
EDGE_PACKAGES = ("io", "cli", "report", "__main__")
EDGE_LIBRARIES = ("click", "rich", "matplotlib")
#: File formats and file systems, which the core leaves to io/: modules it does not import, and
#: calls it does not make (builtins, and methods of paths and arrays).
FILE_MODULES = ("json", "tomllib", "tomli_w", "csv", "pickle", "pathlib", "shutil", "tempfile")
IO_BUILTINS = ("open", "print", "input")
IO_METHODS = ("read_text", "write_text", "read_bytes", "write_bytes", "tofile", "fromfile", "savetxt", "loadtxt",
              "save", "savez", "load")


def modules(root: Path):
    """``(dotted name below the package, source path)`` of every module under ``root``."""
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        yield ".".join(parts), path


def tree(path: Path) -> ast.Module:
    """The syntax tree of a source file (parsed once per distinct text: the planted copies share most files)."""
    return _parse(path.read_text(encoding="utf-8"))


@functools.lru_cache(maxsize=None)
def _parse(text: str) -> ast.Module:
    return ast.parse(text)


def _definitions(parent: ast.AST, prefix: str = ""):
    """``(qualified name, node)`` of every function and class below ``parent``, nested ones too."""
    for node in ast.iter_child_nodes(parent):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            name = f"{prefix}{node.name}"
            yield name, node
            yield from _definitions(node, name + ".")
        else:
            yield from _definitions(node, prefix)


def oversized(root: Path) -> dict[str, int]:
    """``{module.qualname: lines}`` of the functions over :data:`MAX_FUNCTION_LINES` and classes
    over :data:`MAX_CLASS_LINES`, counted from the ``def``/``class`` line to the last line of the
    body (docstring included, decorators not: a command's click options are declarations)."""
    found = {}
    for module, path in modules(root):
        for name, node in _definitions(tree(path)):
            lines = node.end_lineno - node.lineno + 1
            limit = MAX_CLASS_LINES if isinstance(node, ast.ClassDef) else MAX_FUNCTION_LINES
            if lines > limit:
                found[f"{module}.{name}" if module else name] = lines
    return found


def imports(root: Path) -> dict[str, set[str]]:
    """Per module, the absolute names it imports anywhere in it (``hexcal.x.y`` for relative
    imports, with each imported name appended as well: ``from . import io`` gives ``hexcal.io``)."""
    package = root.name
    found = {}
    for module, path in modules(root):
        here = [package] + (module.split(".") if module else [])
        if path.name != "__init__.py":
            here = here[:-1]
        names = set()
        for node in ast.walk(tree(path)):
            if isinstance(node, ast.Import):
                names |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom):
                base = ".".join(here[:len(here) - node.level + 1] + [node.module or ""]).strip(".") if node.level \
                    else node.module
                names |= {base} | {f"{base}.{a.name}" for a in node.names}
        found[module] = names
    return found


def concept(name: str, package: str = "hexcal") -> str | None:
    """The top-level module or subpackage of the package that ``name`` lies in (None outside it)."""
    parts = name.split(".")
    return parts[1] if parts[0] == package and len(parts) > 1 else None


def _is_core(module: str) -> bool:
    return bool(module) and module.split(".")[0] not in EDGE_PACKAGES


def core_violations(root: Path) -> list[str]:
    """``module imports name`` for every core module that imports an edge package, an edge
    library or a file-format module, and ``module:line calls name`` for every file or terminal
    I/O call in the core."""
    bad = []
    for module, names in imports(root).items():
        if not _is_core(module):
            continue
        for name in sorted(names):
            top = name.split(".")[0]
            if concept(name, root.name) in EDGE_PACKAGES or top in EDGE_LIBRARIES or top in FILE_MODULES:
                bad.append(f"{module} imports {name}")
    for module, path in modules(root):
        if not _is_core(module):
            continue
        for node in ast.walk(tree(path)):
            if not isinstance(node, ast.Call):
                continue
            f = node.func
            if (isinstance(f, ast.Name) and f.id in IO_BUILTINS) or (isinstance(f, ast.Attribute)
                                                                    and f.attr in IO_METHODS):
                bad.append(f"{module}:{node.lineno} calls {f.id if isinstance(f, ast.Name) else f.attr}")
    return bad


def stated_order(doc: Path = DOC) -> list[str]:
    """The modules in the import order that docs/architecture.md states ("Import order (no
    cycles): `a`, `b` → `c` ...", parenthetical remarks left out): each may import only the ones
    before it."""
    text = " ".join(doc.read_text(encoding="utf-8").split())
    line = re.search(r"Import order \(no cycles\):(.*?)\.\s", text).group(1)
    return [n for n in re.findall(r"`(\w+)`", re.sub(r"\([^)]*\)", "", line))]


def order_violations(root: Path, order: list[str]) -> list[str]:
    """``a imports b`` for every import of a module placed later in ``order`` (the edges, last, may
    import one another); and every cycle between the package's modules (as ``cycle: a -> b -> a``)."""
    rank = {name: k for k, name in enumerate(order)}
    edges = {n for n in rank if n in EDGE_PACKAGES}
    graph: dict[str, set[str]] = {}
    for module, names in imports(root).items():
        a = module.split(".")[0] if module else None
        if a is None:
            continue
        graph.setdefault(a, set()).update(c for c in (concept(n, root.name) for n in names) if c and c != a)
    bad = [f"{a} imports {b}" for a in sorted(graph) for b in sorted(graph[a])
           if a in rank and b in rank and rank[b] > rank[a] and not {a, b} <= edges]
    return bad + [f"cycle: {' -> '.join(c)}" for c in _cycles(graph)]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through each module that lies on one, found by depth-first search."""
    cycles, state = [], {}

    def visit(node, path):
        state[node] = "open"
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == "open":
                cycles.append(path[path.index(nxt):] + [nxt])
            elif nxt not in state:
                visit(nxt, path + [nxt])
        state[node] = "done"

    for node in sorted(graph):
        if node not in state:
            visit(node, [node])
    return cycles


# -- the package as it is ------------------------------------------------------------------------


def test_no_function_or_class_over_the_limits():
    found = oversized(PACKAGE)
    over = {k: v for k, v in found.items() if k not in LONG_FUNCTIONS}
    assert not over, f"over {MAX_FUNCTION_LINES} lines (functions) or {MAX_CLASS_LINES} (classes): {over}"
    # every exemption is still needed, and named where the reader of the layout looks
    assert set(LONG_FUNCTIONS) == set(found), f"exemptions no longer over the limit: {set(LONG_FUNCTIONS) - set(found)}"
    for name in LONG_FUNCTIONS:
        assert f"`{name}`" in DOC.read_text(encoding="utf-8"), name


def test_the_core_does_no_io_and_imports_no_io_terminal_or_plotting_module():
    assert core_violations(PACKAGE) == []


def test_imports_follow_the_stated_order_without_cycles():
    order = stated_order()
    assert order[:3] == ["terms", "frames", "model"] and {"identification", "planning", "io", "cli"} <= set(order)
    on_disk = {m.split(".")[0] for m, _ in modules(PACKAGE) if m}
    assert set(order) <= on_disk, f"docs/architecture.md names modules that do not exist: {set(order) - on_disk}"
    assert order_violations(PACKAGE, order) == []


def test_identification_never_imports_planning():
    names = {n for m, ns in imports(PACKAGE).items() if m.startswith("identification") for n in ns}
    assert "planning" not in {concept(n) for n in names}


# -- the scans can fail ------------------------------------------------------------------------


@pytest.fixture
def planted(tmp_path):
    """A copy of the package to plant violations in."""
    root = tmp_path / "hexcal"
    shutil.copytree(PACKAGE, root, ignore=shutil.ignore_patterns("__pycache__"))
    return root


def test_the_scan_sees_a_planted_long_function_and_class(planted):
    assert oversized(PACKAGE).keys() == LONG_FUNCTIONS.keys()
    body = "".join(f"    x{k} = {k}\n" for k in range(MAX_FUNCTION_LINES))
    with open(planted / "frames.py", "a", encoding="utf-8") as f:
        f.write(f"\n\ndef planted():\n    '''81 lines with this one.'''\n{body}")
    found = oversized(planted)
    assert found.pop("frames.planted") == MAX_FUNCTION_LINES + 2 and found.keys() == LONG_FUNCTIONS.keys()
    methods = "".join(f"    def m{k}(self):\n        return {k}\n" for k in range(MAX_CLASS_LINES // 2))
    (planted / "identification" / "big.py").write_text(f"class Big:\n{methods}", encoding="utf-8")
    assert oversized(planted)["identification.big.Big"] == MAX_CLASS_LINES + 1


@pytest.mark.parametrize("module, line, expected", [
    ("model.py", "import click", "model imports click"),
    ("kinematics.py", "from matplotlib import pyplot", "kinematics imports matplotlib"),
    ("identification/solvers.py", "from ..io.atomic import write_text", "identification.solvers imports hexcal.io"),
    ("planning.py", "    from .cli import common", "planning imports hexcal.cli"),
    ("prediction.py", "    from .report import figures", "prediction imports hexcal.report"),
    ("selection.py", "    import json", "selection imports json"),
    ("frames.py", "    print('x')", "frames:"),
    ("identification/robust.py", "    return path.read_text()", "identification.robust:"),
    ("workspace.py", "    np.save('box.npy', x)", "workspace:"),
])
def test_the_scan_sees_a_planted_edge_import_or_io_call_in_the_core(planted, module, line, expected):
    path = planted / module
    indent = "\n\ndef planted():\n" if line.startswith(" ") else "\n"
    path.write_text(path.read_text(encoding="utf-8") + indent + line + "\n", encoding="utf-8")
    assert [v for v in core_violations(planted) if v.startswith(expected)], core_violations(planted)


def test_the_scan_sees_a_planted_import_against_the_order(planted):
    order = stated_order()
    path = planted / "identification" / "calibrator.py"
    path.write_text(path.read_text(encoding="utf-8") + "\nfrom ..planning import suggest_poses\n", encoding="utf-8")
    found = order_violations(planted, order)
    assert "identification imports planning" in found
    assert any(v.startswith("cycle:") and "identification" in v and "planning" in v for v in found), found
