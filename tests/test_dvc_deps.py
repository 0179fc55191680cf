"""Every module a stage's command imports, transitively within pipeline/ and stages/, is one of
that stage's deps in dvc.yaml: editing it must make `dvc repro` rerun the stage.

Imports are read statically (ast), function-level ones included, since a stage runs those too.
A package's __init__.py counts as imported with the package; one that holds nothing but a
docstring cannot change what a stage computes and need not be listed.
"""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
ROOTS = ("pipeline", "stages")


def module_file(module: str) -> Path | None:
    """The file of a module of this project, or None for a third-party one."""
    parts = module.split(".")
    if parts[0] not in ROOTS:
        return None
    path = REPO.joinpath(*parts)
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    return None


def imported_modules(path: Path) -> set[str]:
    """The modules `path` imports, as dotted names (a `from a import b` gives a.b when b is a
    module, else a)."""
    tree = ast.parse(path.read_text(), str(path))
    package = ".".join(path.relative_to(REPO).with_suffix("").parts[:-1])
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            out.add(base)
            for alias in node.names:
                if module_file(f"{base}.{alias.name}"):
                    out.add(f"{base}.{alias.name}")
    return out


def closure(module: str) -> set[Path]:
    """The project files that running `python -m module` imports, its own included."""
    seen: set[Path] = set()
    todo = [module]
    while todo:
        name = todo.pop()
        parts = name.split(".")
        # importing a.b.c runs a/__init__.py and a/b/__init__.py first
        for k in range(1, len(parts) + 1):
            path = module_file(".".join(parts[:k]))
            if path and path not in seen:
                seen.add(path)
                todo.extend(imported_modules(path))
    return seen


def needs_listing(path: Path) -> bool:
    if path.name != "__init__.py":
        return True
    body = ast.parse(path.read_text()).body
    return any(not (isinstance(n, ast.Expr) and isinstance(n.value, ast.Constant)) for n in body)


def stages() -> list[tuple[str, str, list[str]]]:
    """(stage, module run by its cmd, deps) for every stage, foreach/matrix expanded by name."""
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    out = []
    for name, stage in dvc.items():
        body = stage.get("do", stage)
        match = re.search(r"-m (stages\.\w+)", body["cmd"])
        assert match, f"stage {name}: its cmd does not run a stages.* module"
        deps = [d for d in body.get("deps", []) if isinstance(d, str) and "${" not in d]
        out.append((name, match.group(1), deps))
    return out


def covered(path: Path, deps: list[str]) -> bool:
    rel = path.relative_to(REPO).as_posix()
    return any(rel == d.rstrip("/") or rel.startswith(d.rstrip("/") + "/") for d in deps)


@pytest.mark.parametrize("stage,module,deps", stages(), ids=[s[0] for s in stages()])
def test_every_imported_module_is_a_dep_of_the_stage(stage, module, deps):
    missing = sorted(
        p.relative_to(REPO).as_posix()
        for p in closure(module)
        if needs_listing(p) and not covered(p, deps)
    )
    assert not missing, f"dvc.yaml stage '{stage}' imports but does not depend on {missing}"


def test_the_import_reader_follows_function_level_and_relative_imports(tmp_path):
    # the evaluate stage imports torch-heavy modules lazily; they must still be found
    files = {p.relative_to(REPO).as_posix() for p in closure("stages.evaluate")}
    assert "pipeline/estimators/networks/__init__.py" in files
    assert "pipeline/estimators/networks/storage.py" in files
    assert "stages/evaluate.py" in files


def _params_of(stage: dict) -> list[str]:
    body = stage.get("do", stage)
    return [p for p in body.get("params", []) if isinstance(p, str)]


def test_a_stage_that_reads_the_non_linear_range_reruns_when_it_changes():
    """The stages that score with params.yaml evaluate.ay_nl (stages.common.ay_nl_of: the
    tuning cost, the search's validation KPIs, the hybrids' fusion cost) list it, so changing
    it reruns what it changes (issue 23)."""
    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    readers = []
    for name, module, _ in stages():
        source = (REPO / Path(*module.split("."))).with_suffix(".py").read_text()
        if "ay_nl_of(" in source or "EvaluateSettings" in source:
            readers.append(name)
            listed = _params_of(dvc[name])
            assert "evaluate" in listed or "evaluate.ay_nl" in listed, (
                f"dvc.yaml stage '{name}' reads evaluate.ay_nl but does not list it in params"
            )
    assert {"tune", "search", "hybrid", "causal_network", "causal_hybrid", "evaluate"} <= set(
        readers
    )


@pytest.mark.parametrize("stage", ["search", "hybrid", "causal_network", "causal_hybrid"])
def test_a_search_stage_lists_each_search_key_and_only_the_budget_in_use(stage):
    """The stages that search networks list every key of params.yaml `search:` they read, one
    by one, and of `search.budgets` only the one in use: editing another budget (tiny, paper)
    reruns none of them (issue 23)."""
    import dataclasses

    from pipeline.tuning.search import SearchSettings

    dvc = yaml.safe_load((REPO / "dvc.yaml").read_text())["stages"]
    listed = set(_params_of(dvc[stage]))
    fields = {f"search.{f.name}" for f in dataclasses.fields(SearchSettings)}
    assert fields - {"search.budgets"} <= listed, f"{stage}: {fields - listed}"
    assert "search.budgets.${search.budget}" in listed
    assert not {"search", "search.budgets"} & listed
