"""training/'s stages import one way: each only the stages its ``__init__`` names after "May import:"."""

import ast
import re
from graphlib import CycleError, TopologicalSorter
from pathlib import Path

import training

ROOT = Path(training.__file__).parent
STAGES = sorted(path.parent.name for path in ROOT.glob("*/__init__.py"))


def allowed_stages(stage):
    """The stages named (as ``training.X``) after "May import:" in the stage's ``__init__`` docstring."""
    docstring = ast.get_docstring(ast.parse((ROOT / stage / "__init__.py").read_text())) or ""
    assert "May import:" in docstring, f"training/{stage}/__init__.py does not say what it may import"
    return set(re.findall(r"training\.(\w+)", docstring.split("May import:", 1)[1]))


def imported_training_modules(path):
    """Every ``training.…`` module ``path`` imports, anywhere in the file, as a dotted name."""
    package = ".".join(path.relative_to(ROOT.parent).with_suffix("").parts[:-1])
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                module = ".".join([*base, node.module] if node.module else base)
            else:
                module = node.module
            names.add(module)
            names |= {f"{module}.{alias.name}" for alias in node.names}
    return {name for name in names if name == "training" or name.startswith("training.")}


def test_every_stage_imports_only_the_stages_it_names():
    for stage in STAGES:
        allowed = allowed_stages(stage) | {stage}
        assert allowed <= set(STAGES), f"training/{stage} names stages that do not exist: {allowed - set(STAGES)}"
        for path in sorted((ROOT / stage).rglob("*.py")):
            where = path.relative_to(ROOT.parent)
            for module in imported_training_modules(path):
                used = module.split(".")[1] if "." in module else "training"
                assert used in STAGES, f"{where} imports {module}, which is not a stage (the commands sit above them)"
                assert used in allowed, f"{where} imports {module}: {stage} may not use {used}"


def test_the_stages_form_no_cycle():
    graph = {stage: allowed_stages(stage) for stage in STAGES}
    try:
        order = list(TopologicalSorter(graph).static_order())
    except CycleError as cycle:
        raise AssertionError(f"the stages' import lines form a cycle: {cycle.args[1]}") from None
    assert sorted(order) == STAGES


def test_at_most_the_commands_stay_at_the_top():
    top_modules = sorted(path.stem for path in ROOT.glob("*.py") if path.stem != "__init__")
    assert top_modules == ["budgeted_run", "build_hand_model", "train_detnet", "train_iknet"]
