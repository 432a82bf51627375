"""The product does not import the lab: nothing under offboard/trainer imports the experiments."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _imports(path):
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            yield node.module


def test_no_trainer_module_imports_the_experiments():
    modules = sorted((ROOT / "offboard" / "trainer").rglob("*.py"))
    assert len(modules) >= 10  # the folder is there and read
    offending = {
        str(path.relative_to(ROOT)): name
        for path in modules
        for name in _imports(path)
        if name.startswith("cvarl.offboard.experiments")
    }
    assert offending == {}


def test_the_trainer_learns_from_the_learning_package():
    names = set(_imports(ROOT / "offboard" / "trainer" / "learning.py"))
    assert {"cvarl.offboard.learning.episodes", "cvarl.offboard.learning.tasks"} <= names
