"""The package's folders are its layers: every import (module level or inside a function) points down
the order below or stays in its own folder, no two modules import each other through any chain, and
modules and functions stay small enough to read (issue 15)."""

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "cdrf_bake"
# bottom to top; folders on one rank do not import each other
RANK = {"core": 0, "model": 1, "io": 2, "geometry": 3, "render": 3, "physics": 3,
        "analysis": 4, "pipeline": 5, "studies": 6, "cli": 7}
MAX_MODULE_LINES = 600
MAX_FUNCTION_LINES = 150
NUMBA_KERNELS = {("physics/scatter.py", "_build_kernels")}  # the jitted photon loops, built in one closure


def modules():
    return sorted(p for p in PKG.rglob("*.py") if "__pycache__" not in p.parts)


def name_of(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imports(path: Path) -> set[str]:
    """Absolute cdrf_bake modules that ``path`` imports anywhere in its body."""
    out = set()
    me = name_of(path).split(".")
    package = me if path.name == "__init__.py" else me[:-1]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                base = ".".join(package[:len(package) - node.level + 1] + ([base] if base else []))
            if not base.startswith("cdrf_bake"):
                continue
            for alias in node.names:  # `from cdrf_bake.model import lut` imports the module lut
                sub = f"{base}.{alias.name}"
                out.add(sub if (PKG.parent / (sub.replace(".", "/") + ".py")).exists() else base)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("cdrf_bake"))
    return out


def layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in RANK else None


def test_every_module_sits_in_a_layer():
    loose = [name_of(p) for p in modules() if layer(name_of(p)) is None
             and name_of(p) not in ("cdrf_bake", "cdrf_bake.__main__")]
    assert loose == []


def test_imports_point_down():
    upward = []
    for p in modules():
        me = name_of(p)
        mine = layer(me)
        if mine is None:
            continue
        for dep in imports(p):
            theirs = layer(dep)
            if theirs is None or theirs == mine:
                continue
            if RANK[theirs] >= RANK[mine]:
                upward.append(f"{me} -> {dep}")
    assert upward == []


def test_no_import_cycles():
    graph = {name_of(p): {d for d in imports(p) if d != name_of(p)} for p in modules()}
    graph = {k: {d for d in v if d in graph and not d.endswith("__init__") and d != "cdrf_bake"} for k, v in graph.items()}
    cycles, state = [], {}

    def visit(n, stack):
        state[n] = 1
        for d in sorted(graph.get(n, ())):
            if state.get(d) == 1:
                cycles.append(" -> ".join(stack[stack.index(d):] + [d]))
            elif d not in state:
                visit(d, stack + [d])
        state[n] = 2

    for n in sorted(graph):
        if n not in state:
            visit(n, [n])
    assert cycles == []


def test_folders_say_what_lives_there():
    missing = [str(p.relative_to(PKG)) for p in sorted(PKG.glob("*/__init__.py"))
               if p.parent.name in RANK and not ast.get_docstring(ast.parse(p.read_text()))]
    assert missing == []


def test_modules_and_functions_are_readable():
    long_modules, long_functions = [], []
    for p in modules():
        rel = p.relative_to(PKG).as_posix()
        n = len(p.read_text().splitlines())
        if n > MAX_MODULE_LINES:
            long_modules.append(f"{rel}: {n}")
        for node in ast.walk(ast.parse(p.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)) and (rel, node.name) not in NUMBA_KERNELS:
                length = node.end_lineno - node.lineno + 1
                if length > MAX_FUNCTION_LINES:
                    long_functions.append(f"{rel}:{node.name}: {length}")
    assert long_modules == [] and long_functions == []


@pytest.mark.parametrize("path", ["cdrf_bake/core/errors.py"])
def test_the_checker_sees_imports(path):
    """The checker itself: a module known to import nothing of ours, and one known to import plenty."""
    assert imports(PKG.parent / path) == set()
    assert "cdrf_bake.pipeline.run" in imports(PKG / "cli" / "main.py") or any(
        d.startswith("cdrf_bake.pipeline") for d in imports(PKG / "cli" / "main.py"))
