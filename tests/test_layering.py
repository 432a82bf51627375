"""Layering: what may import what, and where learners live (on the AST)."""

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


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


def _modules(folder):
    modules = sorted((ROOT / folder).rglob("*.py"))
    assert len(modules) >= 10, folder  # the folder is there and read
    return modules


def test_neither_the_simulator_nor_the_trainer_imports_the_robot():
    # The demo composes every part (it reads camera frames with the robot's blob
    # extractor); every other module reaches what both sides need through cvarl.shared.
    modules = _modules("sim") + [
        path for path in _modules("offboard") if "demo" not in path.relative_to(ROOT).parts
    ]
    offending = {
        str(path.relative_to(ROOT)): name
        for path in modules
        for name in _imports(path)
        if name == "cvarl.onboard" or name.startswith("cvarl.onboard.")
    }
    assert offending == {}


_LEARNING_METHODS = {"update", "imitate", "fit"}
_ACTING_METHODS = {"act", "choose", "greedy", "values"}


def _learners(paths):
    """Classes that act and learn (an update-like and an act-like method, own or inherited)."""
    classes = {}
    for path in paths:
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.ClassDef):
                methods = {item.name for item in node.body if isinstance(item, ast.FunctionDef)}
                bases = {base.id for base in node.bases if isinstance(base, ast.Name)}
                classes[node.name] = (str(path.relative_to(ROOT)), methods, bases)

    def methods_of(name):
        _, methods, bases = classes.get(name, ("", set(), set()))
        return methods.union(*(methods_of(base) for base in bases))

    return {
        name: path
        for name, (path, _, _) in classes.items()
        if methods_of(name) & _LEARNING_METHODS and methods_of(name) & _ACTING_METHODS
    }


def test_the_learners_live_in_the_learning_package_and_none_in_the_simulator():
    assert _learners(_modules("sim")) == {}
    found = _learners(_modules("offboard/learning"))
    # The check would see a learner where there is one: every learner class is found,
    # a subclass that inherits its acting methods among them.
    assert {"SparseQ", "BatchQ", "BatchTileQ", "FittedTileQ"} <= set(found)
