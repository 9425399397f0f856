"""House rules of the test suite itself (CONTRIBUTING.md). Pure."""

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent


def test_no_test_module_imports_another():
    """Shared helpers live in helper modules (flying.py, fakes.py, mission_texts.py, forgery.py, ...):
    a test module imported by another runs its module-level code twice and ties their fates."""
    crossing = []
    for path in sorted(TESTS.glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([alias.name for alias in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            crossing += [f"{path.name}:{node.lineno} imports {name}" for name in names if name.startswith("test_")]
    assert crossing == []
