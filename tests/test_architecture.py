"""The package's layers: imports go only downward, and no module imports itself round a cycle.

The import graph is built from the source with :mod:`ast`: every ``import`` and ``from ... import``
of a ``safestop`` module, at module level or inside a function, and those under
``if TYPE_CHECKING:`` as well (a type-only import is still a dependency a reader must follow).
docs/architecture.md draws the layers.
"""

from __future__ import annotations

import ast
import re
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

# Lowest first. A module may import its own layer and the layers before it, never one after it.
LAYERS: list[tuple[str, ...]] = [
    ("safestop.errors", "safestop.io", "safestop.stats", "safestop.console"),
    ("safestop.model",),
    ("safestop.control",),
    ("safestop.policies",),
    ("safestop.plants",),
    ("safestop.sim",),
    ("safestop.reporting",),
    ("safestop.gtfs",),
    ("safestop.experiments",),
    ("safestop.envs", "safestop.serve"),
    ("safestop.cli", "safestop.__main__"),  # python -m safestop runs the command line
]


def _modules() -> dict[str, Path]:
    out = {}
    for path in (SRC / "safestop").rglob("*.py"):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _resolve(name: str) -> str | None:
    while name and name not in MODULES:
        name = name.rpartition(".")[0]
    return name or None


def _imports(module: str, path: Path) -> set[str]:
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, base] if base else anchor)
            names = [f"{base}.{a.name}" if f"{base}.{a.name}" in MODULES else base for a in node.names]
        else:
            continue
        for name in names:
            target = _resolve(name) if name.startswith("safestop") else None
            if target and target != module:
                found.add(target)
    return found


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def _layer(module: str) -> int:
    for rank, prefixes in enumerate(LAYERS):
        if any(module == p or module.startswith(p + ".") for p in prefixes):
            return rank
    raise AssertionError(f"{module} is in no layer: add it to LAYERS and to docs/architecture.md")


@pytest.mark.parametrize("module", sorted(m for m in MODULES if m != "safestop"))
def test_imports_only_go_down(module: str) -> None:
    rank = _layer(module)
    upward = sorted(t for t in GRAPH[module] if t != "safestop" and _layer(t) > rank)
    assert not upward, f"{module} (layer {rank}) imports from higher layers: {upward}"
    assert "safestop" not in GRAPH[module], f"{module} imports the top-level package (import the module itself)"


def test_no_import_cycle() -> None:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in GRAPH[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(GRAPH):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


@pytest.mark.parametrize("statement", ["import safestop.cli", "import safestop", "import safestop.model"])
def test_light_imports_stay_light(statement: str) -> None:
    heavy_names = "('numba', 'pandas', 'matplotlib', 'dask')"
    code = f"import sys; {statement}; print(','.join(sorted(m for m in {heavy_names} if m in sys.modules)))"
    heavy = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.strip()
    assert heavy == "", f"`{statement}` imports {heavy}"


# --- only the command line speaks of flags --------------------------------------------------------
# The packages that may name a flag: the command line only.
SPEAK_OF_FLAGS = ("cli",)
# Flags of other programs, which safestop passes on: SUMO's and netconvert's command lines.
OTHER_PROGRAMS = {"plants/sumo/plant.py", "plants/sumo/network.py"}
_FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the string constants that are docstrings (they describe, they are not messages)."""
    found = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Module | ast.ClassDef | ast.FunctionDef | ast.AsyncFunctionDef) and node.body:
            first = node.body[0]
            if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant):
                found.add(id(first.value))
    return found


def _flag_literals(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    skip = _docstrings(tree)
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
            out += [f"{node.lineno}: {flag}" for flag in _FLAG.findall(node.value)]
    return out


def test_no_flag_is_named_below_the_command_line() -> None:
    """Messages below cli/ name fields; only cli/ turns a field into a flag (docs/architecture.md)."""
    found = []
    for path in sorted((SRC / "safestop").rglob("*.py")):
        rel = path.relative_to(SRC / "safestop").as_posix()
        if rel.split("/")[0] in SPEAK_OF_FLAGS or rel in OTHER_PROGRAMS:
            continue
        found += [f"{rel}:{hit}" for hit in _flag_literals(path)]
    assert not found, f"string literals naming a command-line flag below cli/: {found}"


def test_the_flag_scan_finds_a_flag() -> None:
    """The scan itself: a message naming a flag is found, a docstring or a comment is not."""
    import tempfile

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.py"
        path.write_text('"""Use --out."""\n# --out\nX = f"--out {1} must be new"\nY = "a-b--c"\n', encoding="utf-8")
        assert _flag_literals(path) == ["3: --out"]
