"""Imports inside pipeline/ run only downward through the layers of docs/architecture.md, and
no file of pipeline/ grows past MAX_LINES.

Imports are read statically (ast), function-level ones and those under TYPE_CHECKING included,
as tests/test_dvc_deps.py reads them: a module may import from its own layer or a lower one,
never from a higher one. LAYERS is the map of docs/architecture.md ("Inside `pipeline/`, bottom
up"); the two must change together. A module's layer is that of the longest dotted prefix of
its name in LAYERS, and every module under pipeline/ must have one, so a new module is given
its layer when it is added.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PACKAGE = REPO / "pipeline"

FOUNDATIONS, DATA, MODELS, FITTING, JUDGING, OUTSIDE = range(1, 7)
LAYER_NAMES = {
    FOUNDATIONS: "foundations",
    DATA: "data",
    MODELS: "models",
    FITTING: "fitting",
    JUDGING: "judging",
    OUTSIDE: "outside",
}

# the longest prefix wins: "pipeline" alone is the package's __init__.py (and nothing else,
# since every other module is listed by a longer prefix)
LAYERS = {
    # 1 foundations: imported by everything, importing nothing of the project above them
    "pipeline": FOUNDATIONS,
    "pipeline.schema": FOUNDATIONS,
    "pipeline.settings": FOUNDATIONS,
    "pipeline.signal": FOUNDATIONS,
    "pipeline.reproducibility": FOUNDATIONS,
    "pipeline.metrics": FOUNDATIONS,
    # 2 data: vendor logs to cleaned, split manoeuvres; the simulator
    "pipeline.io": DATA,
    "pipeline.clean": DATA,
    "pipeline.split": DATA,
    "pipeline.ingest": DATA,
    "pipeline.sim": DATA,
    "pipeline.dataset": DATA,
    "pipeline.compensation": DATA,
    # 3 models: the vehicle model, the estimators, and running them over manoeuvres
    "pipeline.vehicle": MODELS,
    "pipeline.identify": MODELS,
    "pipeline.estimators": MODELS,
    "pipeline.scoring": MODELS,
    # 4 fitting
    "pipeline.tuning": FITTING,
    # 5 judging: the test set's bootstrap, claims and reports
    "pipeline.kpi": JUDGING,
    "pipeline.ablation": JUDGING,
    "pipeline.consistency": JUDGING,
    "pipeline.contrasts": JUDGING,
    "pipeline.scoring_pool": JUDGING,
    "pipeline.evaluate": JUDGING,
    "pipeline.evidence": JUDGING,
    "pipeline.robust": JUDGING,
    "pipeline.startup": JUDGING,
    "pipeline.reporting": JUDGING,
    "pipeline.gate": JUDGING,
    # 6 outside: MLflow, serving, the command line
    "pipeline.tracking": OUTSIDE,
    "pipeline.mlflow_model": OUTSIDE,
    "pipeline.mlflow_ui": OUTSIDE,
    "pipeline.results": OUTSIDE,
    "pipeline.predict": OUTSIDE,
    "pipeline.cli": OUTSIDE,
}

# a file of pipeline/ past this many lines has more than one job (issue 23 split the last ones)
MAX_LINES = 500


def module_name(path: Path) -> str:
    parts = path.relative_to(REPO).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def is_module(name: str) -> bool:
    path = REPO.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def layer(name: str) -> int | None:
    """The layer of a module of the package by its longest prefix in LAYERS (the bare
    "pipeline" is the package's __init__.py alone); None where LAYERS has no layer for it."""
    if name == "pipeline":
        return LAYERS[name]
    parts = name.split(".")
    for k in range(len(parts), 1, -1):
        prefix = ".".join(parts[:k])
        if prefix in LAYERS:
            return LAYERS[prefix]
    return None


def read_imports(source: str, package: str) -> list[tuple[int, str]]:
    """(line, module) for every module of the package that `source`, a module of `package`,
    imports anywhere in its body: `from a import b` gives a.b when b is a module, else a;
    relative imports resolved against `package`."""
    out = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            out += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            targets = [f"{base}.{a.name}" for a in node.names if is_module(f"{base}.{a.name}")]
            out += [(node.lineno, t) for t in targets or [base]]
    return [(line, name) for line, name in out if name.split(".")[0] == "pipeline"]


def imports(path: Path) -> list[tuple[int, str]]:
    own = module_name(path)
    package = own if path.name == "__init__.py" else own.rpartition(".")[0]
    return read_imports(path.read_text(), package)


MODULES = sorted(PACKAGE.rglob("*.py"))


def test_every_module_has_a_layer():
    unmapped = [module_name(p) for p in MODULES if layer(module_name(p)) is None]
    assert not unmapped, f"modules without a layer in LAYERS (and docs/architecture.md): {unmapped}"


@pytest.mark.parametrize("path", MODULES, ids=[module_name(p) for p in MODULES])
def test_imports_only_run_down_the_layers(path):
    own = layer(module_name(path))
    upward = [
        f"line {line}: {name} ({LAYER_NAMES[layer(name)]})"
        for line, name in imports(path)
        if layer(name) is not None and own is not None and layer(name) > own
    ]
    assert not upward, f"{module_name(path)} ({LAYER_NAMES[own]}) imports from above: {upward}"


def test_the_import_reader_sees_function_level_and_relative_imports():
    source = (
        "from .. import schema\n"
        "from ..signal import LowPass\n"
        "from . import catalogue\n"
        "if True:\n"
        "    import pipeline.tracking\n"
        "def f():\n"
        "    from pipeline.tuning.tune import tune\n"
        "import numpy\n"
    )
    found = {name: line for line, name in read_imports(source, "pipeline.estimators")}
    assert found == {
        "pipeline.schema": 1,
        "pipeline.signal": 2,
        "pipeline.estimators.catalogue": 3,
        "pipeline.tracking": 5,
        "pipeline.tuning.tune": 7,
    }
    layers = {name: layer(name) for name in found}
    assert layers == {
        "pipeline.schema": FOUNDATIONS,
        "pipeline.signal": FOUNDATIONS,
        "pipeline.estimators.catalogue": MODELS,
        "pipeline.tracking": OUTSIDE,
        "pipeline.tuning.tune": FITTING,
    }
    assert layer("pipeline") == FOUNDATIONS and layer("pipeline.nowhere") is None


def test_no_file_grows_past_the_line_limit():
    over = sorted(
        p.relative_to(REPO).as_posix()
        for p in MODULES
        if len(p.read_text().splitlines()) > MAX_LINES
    )
    assert not over, f"over {MAX_LINES} lines: {over}"


# a stage script loads, calls, saves and logs (docs/architecture.md); past this it holds logic
# that belongs in pipeline/. stages/common.py is the stages' shared helper, not a stage.
STAGE_MAX_LINES = 100


def test_no_stage_script_grows_past_its_line_limit():
    over = {
        p.name: n
        for p in sorted((REPO / "stages").glob("*.py"))
        if p.name not in ("__init__.py", "common.py")
        and (n := len(p.read_text().splitlines())) > STAGE_MAX_LINES
    }
    assert not over, f"stage scripts over {STAGE_MAX_LINES} lines: {over}"
