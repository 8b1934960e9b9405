"""The layering rules, enforced: each package imports only the packages below it, the pure
cores never import rclpy, and no package imports itself in a circle.

Read from the source (``ast``, every import, those inside functions too), so a lazy import
that breaks a rule is caught as well as a top-level one. The order and the rclpy-free list
are ``attitude_common.layers``' (defined once; the README's layout table and
docs/architecture.md follow the order, checked here).
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

from attitude_common.layers import LAYERS, RCLPY_FREE, ROS_PACKAGES

ROOT = Path(__file__).resolve().parents[2]

def _modules() -> dict[str, Path]:
    out = {}
    for pkg in LAYERS:
        for f in (ROOT / pkg).rglob("*.py"):
            rel = f.relative_to(ROOT).with_suffix("")
            name = ".".join(rel.parts)
            out[name.removesuffix(".__init__")] = f
    return out


def _runtime_nodes(tree: ast.AST) -> list[ast.AST]:
    """Every node of ``tree`` but those under ``if TYPE_CHECKING:`` (never run)."""
    out: list[ast.AST] = []
    todo = [tree]
    while todo:
        node = todo.pop()
        out.append(node)
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                todo.extend(child.orelse)
                continue
            todo.append(child)
    return out


def _imports(path: Path, module: str) -> set[str]:
    """Every module ``path`` imports at run time, absolute (relative imports resolved)."""
    out: set[str] = set()
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    for node in _runtime_nodes(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.rsplit(".", node.level - 1)[0] if node.level > 1 else package
                mod = f"{base}.{node.module}" if node.module else base
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)
    return out


MODULES = _modules()
#: the rclpy-free modules (``attitude_common.layers.RCLPY_FREE``, a package expanded)
PURE = tuple(sorted({m for name in RCLPY_FREE for m in MODULES
                     if m == name or m.startswith(name + ".")}))
GRAPH = {m: {i for i in _imports(p, m) if i in MODULES} | {i.split(".")[0] for i in
                                                             _imports(p, m)}
         for m, p in MODULES.items()}


def test_every_package_imports_only_the_layers_below_it() -> None:
    rank = {p: i for i, p in enumerate(LAYERS)}
    bad = sorted(f"{m} -> {i}" for m, deps in GRAPH.items() for i in deps
                 if i in MODULES and rank[i.split(".")[0]] > rank[m.split(".")[0]])
    assert not bad, bad


def test_the_docs_list_the_layers_in_their_order() -> None:
    """The README's layout table and docs/architecture.md's layer table name the packages
    in ``LAYERS`` order (one definition; the docs follow it)."""
    for page in (ROOT / "README.md", ROOT / "docs" / "architecture.md"):
        rows = [m.group(1) for line in page.read_text(encoding="utf-8").splitlines()
                if line.startswith("|") and (m := re.search(r"`(\w+)/`", line))]
        assert [r for r in rows if r in LAYERS] == list(LAYERS), page.name


def test_the_pure_cores_never_reach_ros() -> None:
    bad = []
    for name in RCLPY_FREE:
        assert any(m == name or m.startswith(name + ".") for m in MODULES), \
            f"{name}: no such module or package (update attitude_common.layers.RCLPY_FREE)"
    for start in PURE:
        seen, todo = set(), [start]
        while todo:
            m = todo.pop()
            if m in seen:
                continue
            seen.add(m)
            for dep in GRAPH[m]:
                if dep.split(".")[0] in ROS_PACKAGES:
                    bad.append(f"{start}: {m} imports {dep}")
                elif dep in MODULES:
                    todo.append(dep)
    assert not bad, bad


#: the circles that stand today (strongly connected groups of modules), each to be taken
#: apart (the campaign engine, #22); the test fails on any other, and on one of these that
#: is gone or changed (then change it here)
KNOWN_CIRCLES: set[frozenset[str]] = set()  # none left


def _circles(edges: dict[str, set[str]]) -> set[frozenset[str]]:
    """The strongly connected groups of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    out: set[frozenset[str]] = set()

    def visit(m: str) -> None:
        index[m] = low[m] = len(index)
        stack.append(m)
        on_stack.add(m)
        for d in sorted(edges[m]):
            if d not in index:
                visit(d)
                low[m] = min(low[m], low[d])
            elif d in on_stack:
                low[m] = min(low[m], index[d])
        if low[m] == index[m]:
            group = set()
            while True:
                x = stack.pop()
                on_stack.discard(x)
                group.add(x)
                if x == m:
                    break
            if len(group) > 1:
                out.add(frozenset(group))

    for m in sorted(edges):
        if m not in index:
            visit(m)
    return out


def test_no_module_imports_itself_in_a_circle() -> None:
    """Among modules of one package (across packages the layers already forbid it)."""
    edges = {m: {d for d in deps if d in MODULES and d != m
                 and d.split(".")[0] == m.split(".")[0]} for m, deps in GRAPH.items()}
    assert _circles(edges) == KNOWN_CIRCLES


#: the longest a function outside the tests may be without a waiver [lines]
MAX_FUNCTION_LINES = 80
WAIVER = "# long-function:"


def _long_functions() -> list[str]:
    """Functions over MAX_FUNCTION_LINES lines (decorators excluded, docstring included) in
    the product packages, the tools, the benches and the examples, unless their ``def`` line
    or the comment block right above it says ``# long-function: <why>``, with a reason."""
    out = []
    for pkg in (*LAYERS, "tools", "bench", "examples"):
        for f in sorted((ROOT / pkg).rglob("*.py")):
            lines = f.read_text(encoding="utf-8").splitlines()
            for node in ast.walk(ast.parse("\n".join(lines))):
                if not isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                    continue
                length = (node.end_lineno or node.lineno) - node.lineno + 1
                if length <= MAX_FUNCTION_LINES:
                    continue
                k = node.lineno - 1  # the def line, and the comment block right above it
                while k > 0 and lines[k - 1].lstrip().startswith("#"):
                    k -= 1
                near = " ".join(x.strip().lstrip("#") for x in lines[k:node.lineno])
                reason = near.partition(WAIVER.lstrip("# "))[2].strip()
                if len(reason) < 20:  # a waiver says why, in words
                    out.append(f"{f.relative_to(ROOT)}:{node.lineno} {node.name}: {length} "
                               f"lines")
    return out


def test_no_function_is_over_80_lines_without_a_waiver_that_says_why() -> None:
    assert not _long_functions(), _long_functions()
