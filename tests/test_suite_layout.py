"""The test suite's own shape: no test module imports another (what they share lives in helper
modules such as tests/helpers.py, or in conftest.py), so each file runs alone and in any order."""

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def imported_modules(path: Path) -> set[str]:
    """Top-level names of the modules ``path`` imports anywhere in its body (in functions too)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module.split(".")[0])
        elif isinstance(node, ast.Import):
            out.update(a.name.split(".")[0] for a in node.names)
    return out


def test_no_test_module_imports_another():
    test_modules = {p.stem for p in TESTS.glob("test_*.py")}
    found = [f"{p.name} imports {m}" for p in sorted(TESTS.glob("*.py"))
             for m in sorted(imported_modules(p) & test_modules)]
    assert found == []


def test_the_checker_sees_imports(tmp_path):
    probe = tmp_path / "probe.py"
    probe.write_text("import os\nfrom helpers import run\n\ndef f():\n    from test_cli import x\n    import test_fit.sub\n")
    assert imported_modules(probe) == {"os", "helpers", "test_cli", "test_fit"}
