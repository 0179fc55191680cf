"""params.yaml is the one place a tunable number lives (docs/architecture.md, "Where each setting
lives"): a default in pipeline/ for an argument or dataclass field that bears a params.yaml
key's name must be the value params.yaml gives that key, and where params.yaml gives the key
several values (a gate's and evaluate's bootstrap_resamples) there must be no default at all. A library default that drifts
from params.yaml (SearchBudget's pruner "hyperband" against the budgets' asha, a bootstrap
count or confidence of its own) would make a library call compute something else than the
stage that reads params.yaml.

The scan reads the source (ast): function defaults, dataclass field defaults (``field(default=
...)`` included) and module constants named like a key, resolving a default that names a
module constant. Names that mean something else in the library than in params.yaml are listed
in HOMONYMS with what each means; a list-valued key (a search box) bounds what a parameter may
take, so it constrains no default.
"""

from __future__ import annotations

import ast
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]

# library name -> why its default is not the params.yaml key of the same name
HOMONYMS = {
    "mu": "Vehicle.mu: a model's friction, 1.0 (dry) unless given; vehicle.mu: null, "
    "identified from the data",
    "n_workers": "write_campaign's processes: a count that no result depends on (tested), one "
    "for a library call; simulate.n_workers: the stage's",
    "window": "NetworkSpec/SampleSet.window: the LSTM's input window in samples; "
    "filter.window: the FIR's taper",
    "lr": "TrainConfig.lr / SearchSpace.lr: the learning rate; vehicle.lr: CG to rear axle",
    "mode": "a module-level loop variable of the LSTM mode; filter.mode: the low-pass's phase",
    "device": "where a network is loaded or trained ('cpu' for a library call); search.device: "
    "the stage's choice, 'auto'",
    "seed": "a library function's own reproducible default seed; params.yaml seed: the "
    "pipeline's, which every stage passes",
    "method": "uncertainty.METHOD: the uncertainty method; identify.method: the tyre "
    "identification's",
    "budget": "a findings or evaluation field holding budget lines; search.budget: its name",
    "seeds": "containers of seeded runs; the budgets' seeds: how many",
    "artifacts": "results.Evaluation.artifacts: logged files; search.artifacts: the store",
    "timeout_s": "tracking.store.probe: the tracking server's probe; the budgets': trials",
    "n_manoeuvres": "cost_of's count of the data's manoeuvres; simulate.n_manoeuvres: the "
    "campaign's size",
    "antisymmetric": "a network's or sample set's own flag; the budgets': what may be searched",
    "lstm_modes": "SearchSpace.lstm_modes: every mode; the budgets': a restriction or null",
    "patience": "TrainConfig's paper default (20), what the budgets' null stands for",
    "epoch_samples": "TrainConfig's paper default (None: every window an epoch); the budgets'"
    " counts",
    "max_epochs": "TrainConfig's paper default (200); the budgets': a trial's resource",
    "min_epochs": "TrainConfig: 0, no floor; the budgets': Hyperband's first rung",
    "stride": "networks.inference.mc_variance: every sample by default (a library call); "
    "search.uncertainty.stride: the stage's",
    "n_stage1": "tsbo's None: the settings' count; tune/hybrid sections: the counts",
    "n_stage2": "tsbo's None: the settings' count; tune/hybrid sections: the counts",
    "vx_min": "vehicle.VX_MIN: the filters' floor on vx in the model (1 m/s); clean.vx_min: "
    "where a manoeuvre's scored samples begin",
    "min_manoeuvres": "claims/findings: 0, no floor for a library call; gate.min_manoeuvres: "
    "the gate's",
    "sample_rate_hz": "schema.SAMPLE_RATE_HZ: the canonical rate, which ingest.sample_rate_hz "
    "must equal (checked at ingest)",
}


# library name -> the params.yaml key it stands for under another name
ALIASES = {
    "n_resamples": "bootstrap_resamples",
    "margin_pct": "equivalence_pct",
    "close_pct": "equivalence_pct",
    "default_stride": "stride",
    "passes": "passes_ffnn",
    "n_passes": "passes_ffnn",
    "ay_threshold": "ay_nl",
    "nl_ay_threshold": "ay_nl",
}


def _leaves(node: Any, path: tuple[str, ...] = ()) -> list[tuple[tuple[str, ...], Any]]:
    if isinstance(node, dict):
        return [leaf for k, v in node.items() for leaf in _leaves(v, (*path, str(k)))]
    return [(path, node)]


def param_values() -> dict[str, list[tuple[str, Any]]]:
    """params.yaml's scalar leaves by key name: [(dotted path, value)]."""
    params = yaml.safe_load((REPO / "params.yaml").read_text())
    out: dict[str, list[tuple[str, Any]]] = {}
    for path, value in _leaves(params):
        if not isinstance(value, list):
            out.setdefault(path[-1], []).append((".".join(path), value))
    return out


def _constants(tree: ast.Module) -> dict[str, Any]:
    out = {}
    for node in tree.body:
        if isinstance(node, ast.Assign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            if node.value is not None:
                try:
                    value = ast.literal_eval(node.value)
                except ValueError:
                    continue
                for target in targets:
                    if isinstance(target, ast.Name):
                        out[target.id] = value
    return out


def _value(node: ast.expr, constants: dict[str, Any]) -> tuple[bool, Any]:
    """(known, value) of a default expression: a literal, a module constant, field(default=)."""
    if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "field":
        for keyword in node.keywords:
            if keyword.arg == "default":
                return _value(keyword.value, constants)
        return False, None
    if isinstance(node, ast.Name) and node.id in constants:
        return True, constants[node.id]
    try:
        return True, ast.literal_eval(node)
    except ValueError:
        return False, None


def library_defaults(root: Path = REPO / "pipeline") -> list[tuple[str, str, Any]]:
    """(where, name, value) of every default in `root` whose value the source states."""
    out = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        constants = _constants(tree)
        rel = path.relative_to(root.parent).as_posix()
        pairs: list[tuple[int, str, ast.expr]] = []
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                args = node.args.posonlyargs + node.args.args
                tail = args[len(args) - len(node.args.defaults) :]
                defaults = zip(tail, node.args.defaults, strict=True)
                kw = zip(node.args.kwonlyargs, node.args.kw_defaults, strict=True)
                pairs += [(node.lineno, a.arg, d) for a, d in [*defaults, *kw] if d is not None]
            elif isinstance(node, ast.ClassDef):
                pairs += [
                    (s.lineno, s.target.id, s.value)
                    for s in node.body
                    if isinstance(s, ast.AnnAssign)
                    and isinstance(s.target, ast.Name)
                    and s.value is not None
                ]
        pairs += [(0, name.lower(), ast.Constant(value)) for name, value in constants.items()]
        for line, name, node in pairs:
            known, value = _value(node, constants)
            if known:
                out.append((f"{rel}:{line}", name, value))
    return out


def drifting(defaults, values, homonyms) -> list[str]:
    """The defaults named like a params.yaml key that differ from a value params.yaml gives it."""
    bad = []
    for where, name, value in defaults:
        name = ALIASES.get(name, name)
        if name in values and name not in homonyms:
            # a key with several values (gate's and evaluate's bootstrap_resamples) has no one
            # value a default could be: it must be passed
            if any(value != v for _, v in values[name]):
                paths = ", ".join(f"{p}={v!r}" for p, v in values[name])
                bad.append(f"{where}: {name}={value!r}, params.yaml: {paths}")
    return bad


def test_no_library_default_differs_from_params_yaml() -> None:
    bad = drifting(library_defaults(), param_values(), HOMONYMS)
    assert not bad, "library defaults that params.yaml does not give:\n" + "\n".join(bad)


def test_the_scan_finds_a_drifting_default(tmp_path) -> None:
    """The oracle of the check above: a planted module with one drifting default of each kind."""
    pkg = tmp_path / "pipeline"
    pkg.mkdir()
    (pkg / "planted.py").write_text(
        "from dataclasses import dataclass, field\n"
        "BOOTSTRAP = 2000\n"
        "def summarise(x, confidence=0.9, bootstrap_resamples=BOOTSTRAP, power=0.8): ...\n"
        "@dataclass\n"
        "class Budget:\n"
        "    pruner: str = 'hyperband'\n"
        "    workers: int = field(default=2)\n"
    )
    values = {
        "confidence": [("evaluate.confidence", 0.95)],
        "bootstrap_resamples": [("evaluate.bootstrap_resamples", 10000)],
        "power": [("evaluate.power", 0.8)],
        "pruner": [("search.budgets.default.ffnn.pruner", "asha")],
        "workers": [("evaluate.workers", 2)],
    }
    bad = drifting(library_defaults(pkg), values, {})
    names = sorted(line.split(": ")[1].split("=")[0] for line in bad)
    assert names == ["bootstrap_resamples", "confidence", "pruner"]
    # a key with two values in params.yaml: no default can be right
    values["power"].append(("gate.power", 0.9))
    assert len(drifting(library_defaults(pkg), values, {})) == 4


@pytest.mark.parametrize("name", sorted(HOMONYMS))
def test_every_homonym_is_still_a_params_key(name) -> None:
    """A name listed as a homonym that params.yaml no longer has hides nothing: drop it."""
    assert name in param_values(), f"{name} is no params.yaml key"
