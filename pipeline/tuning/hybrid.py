"""Building one hybrid estimator (hybrid: IMU only, hybrid_tyre: with tyre forces): the hybrid
stage's whole recipe over pipeline.estimators.hybrids.

Both candidates are built from what was trained on the train ids, and one is chosen on the
val ids; the test set is never seen.

- ukf_informed_network: the tuned UKF runs causally over every train and val manoeuvre of the
  cleaned data; its beta, std and innovations, low-passed like the other inputs, join the
  low-passed channels; a network search (`search_network`, the search stage's recipe and
  budget) trains on train, selects on val, and calibrates the best network's MC dropout on val.
- network_informed_ukf: of the searched networks of the same measurement set, the one whose
  validation KPIs (recorded in its spec by the search) score best gives the pseudo-measurement;
  the fused UKF's sigma_vy, sigma_r and the pseudo-noise scale are tuned by two-stage BO on val
  (the network's errors on train are in-sample and far too small to weigh it by); its
  covariance std is then recalibrated on val.

The choice: the geometric mean of the four validation KPIs of each candidate run end to end,
as evaluate runs it. `build_hybrid` is the entry point; `HybridSettings` is params.yaml's
`hybrid:` section (the network search takes the `search:` section's settings).
"""

from __future__ import annotations

import dataclasses
import logging
import math
import shutil
import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.estimators.catalogue import NotApplicableError
from pipeline.estimators.filter_batch import pack
from pipeline.estimators.filters import SideslipFilter
from pipeline.estimators.hybrids import (
    Hybrid,
    NetworkInformedFilter,
    UKFInformedNetwork,
    hybrid_variant,
    save_hybrid,
    selection_score,
    with_ukf_features,
)
from pipeline.estimators.networks import TrainedNetwork, load_network, n_parameters
from pipeline.metrics import KPIS
from pipeline.schema import DataError, Manoeuvre
from pipeline.scoring import run_estimators
from pipeline.settings import to_params
from pipeline.signal import LowPass
from pipeline.tuning.objective import FilterObjective
from pipeline.tuning.search import (
    NetworkSearch,
    SearchSettings,
    search_network,
    validation_kpis,
)
from pipeline.tuning.storage import make_storage, study_name
from pipeline.tuning.trials import TrialTracker
from pipeline.tuning.tsbo import tsbo
from pipeline.tuning.tsbo_types import TSBOResult, TwoStageBO

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class FusionSettings(TwoStageBO):
    """The network-informed UKF's two-stage BO of its noise on the validation set."""

    bounds: Mapping[str, Sequence[float]]  # log-scaled; pseudo_beta_scale x the network's std


@dataclass(frozen=True)
class HybridSettings:
    """params.yaml `hybrid:`."""

    storage: str | None  # the UKF-informed network's study: None = the caller's journal file
    fusion: FusionSettings


def val_scores(
    estimator: Hybrid, manoeuvres: Sequence[Manoeuvre], ay_nl: float, confidence: float = 0.95
) -> dict[str, float]:
    """The four KPIs (mean over manoeuvres, deg; _nl over |ay| >= `ay_nl`) and the pooled 95 %
    interval coverage and width of an estimator run end to end on cleaned manoeuvres, as
    evaluate runs it."""
    table = run_estimators(
        {estimator.name: estimator},
        manoeuvres,
        ay_nl,
        progress=False,
        interval_confidence=confidence,
    ).per_manoeuvre
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # no non-linear samples: NaN
        scores = {k: float(np.nanmean(table[k])) for k in KPIS}
    n = table["n_std"].sum()
    scores["coverage"] = float(table["n_covered"].sum() / n) if n else math.nan
    scores["mean_width_deg"] = float(table["width_sum"].sum() / n) if n else math.nan
    return scores


def choose_network(networks: Mapping[str, TrainedNetwork]) -> tuple[str, dict[str, float]]:
    """The network with the best selection score of the validation KPIs its search recorded
    (the first on a tie), and every network's score."""
    scored = {}
    for name, network in networks.items():
        kpis = validation_kpis(network)
        if kpis is None:
            raise DataError(
                f"network '{name}'",
                None,
                "its spec holds no validation KPIs (trained before the search recorded them: "
                "run the search stage again)",
            )
        scored[name] = selection_score(kpis, KPIS)
    if not scored:
        raise DataError("networks", None, "no searched network to give the pseudo-measurement")
    return min(scored, key=scored.get), scored


def searched_networks(folder: str | Path, names: Sequence[str]) -> dict[str, TrainedNetwork]:
    """The networks `names` trained in `folder` (<folder>/<name>/), in that order; one that was
    not trained here (not applicable) is left out with a warning."""
    networks = {}
    for name in names:
        try:
            networks[name] = load_network(Path(folder) / name)
        except NotApplicableError as err:
            log.warning("%s: no pseudo-measurement candidate: %s", name, err)
    return networks


@dataclass
class HybridBuild:
    """A built hybrid: both candidates, their validation scores, the choice."""

    name: str
    ukf_name: str
    candidates: dict[str, Hybrid]
    scores: dict[str, dict[str, float]]
    ranking: dict[str, float]
    choice: str
    pseudo_network: str
    network_scores: dict[str, float]  # the pseudo-measurement networks' selection scores
    network_search: NetworkSearch
    fusion: TSBOResult
    seconds: float

    @property
    def fused(self) -> NetworkInformedFilter:
        return self.candidates["network_informed_ukf"]

    def selection(self) -> dict[str, Any]:
        return {
            "selected_by": "geometric mean of the four validation KPIs",
            "val_scores": self.scores,
            "val_selection_score": self.ranking,
            "pseudo_network": self.pseudo_network,
            "ukf": self.ukf_name,
        }

    def save(self, folder: str | Path) -> Path:
        """models/hybrids/<name>/ (every candidate and hybrid.json), replacing any."""
        folder = Path(folder)
        if folder.exists():
            shutil.rmtree(folder)
        return save_hybrid(self.name, self.candidates, self.choice, folder, self.selection())

    def metrics(self) -> dict[str, float]:
        return {
            f"val_{c}_{k}": v
            for c, s in self.scores.items()
            for k, v in s.items()
            if math.isfinite(v)
        } | {"best_val_loss": self.network_search.study.best_value, "hybrid_seconds": self.seconds}

    def report(self) -> dict[str, Any]:
        search = self.network_search
        return {
            "estimator": self.name,
            "choice": self.choice,
            **self.selection(),
            "ukf_informed_network": {
                "study": search.study.study_name,
                "best_trial": search.study.best_number,
                "best_val_loss": search.study.best_value,
                "params": search.study.best_params,
                "n_parameters": n_parameters(search.network.module),
                "uncertainty": search.network.spec.uncertainty,
                "trials": search.study.trials,
            },
            "network_informed_ukf": {
                "network": self.pseudo_network,
                "tuned": self.fusion.best.params,
                "best_val_cost": self.fusion.best.value,
                "n_evaluations": len(self.fusion.evaluated),
                "box_stage2": self.fusion.box_stage2,
                "std_calibration": self.fused.std_calibration,
            },
            "device": str(search.device),
            "threads": search.threads,
            "seconds": self.seconds,
        }


def build_hybrid(
    name: str,
    clean_train: Sequence[Manoeuvre],
    clean_val: Sequence[Manoeuvre],
    filtered_train: Sequence[Manoeuvre],
    filtered_val: Sequence[Manoeuvre],
    ukf: SideslipFilter,
    networks: Mapping[str, TrainedNetwork],
    lowpass: LowPass,
    settings: HybridSettings,
    search: SearchSettings,
    seed: int,
    study_dir: str | Path,
    ay_nl: float,
    pseudo_network: str | None = None,
    tracker: TrialTracker | None = None,
    worker: bool = False,
) -> HybridBuild | None:
    """Hybrid `name` from its tuned `ukf` (tuned on train) and the searched `networks` of its
    measurement set (name -> network; `pseudo_network` names the one to use, else the best by
    its validation KPIs), on the cleaned and the low-passed train and val manoeuvres (the
    same ids in the same order).

    The UKF-informed network's study lives in `settings.storage` or `study_dir`/study.journal
    (its trials under `study_dir`/trials), the fused filter's in `study_dir`/fusion.log. A
    `worker` only runs network-search trials until that study holds its budget, and returns
    None."""
    start = time.perf_counter()
    combo = hybrid_variant(name)

    def informed(filtered: Sequence[Manoeuvre], clean: Sequence[Manoeuvre]):
        return [
            with_ukf_features(f.data, ukf, lowpass, clean=c.data, source=c.manoeuvre_id)
            for f, c in zip(filtered, clean, strict=True)
        ]

    merged_train, merged_val = (
        informed(filtered_train, clean_train),
        informed(filtered_val, clean_val),
    )
    log.info(
        "%s: UKF features of %s on %d + %d manoeuvres in %.1f s",
        name,
        combo.filter_name,
        len(merged_train),
        len(merged_val),
        time.perf_counter() - start,
    )

    # ---- candidate 1: the UKF-informed network
    study_dir = Path(study_dir)
    network_search = search_network(
        name,
        merged_train,
        merged_val,
        lowpass,
        dataclasses.replace(search, storage=settings.storage),
        seed,
        study_dir,
        ay_nl,
        tracker=tracker,
        worker=worker,
    )
    if network_search is None:
        return None
    ukf_informed = UKFInformedNetwork(name, ukf, network_search.network)

    # ---- candidate 2: the network-informed UKF, its noise tuned on val
    if pseudo_network is None:
        net_name, network_scores = choose_network(networks)
    elif pseudo_network in networks:
        net_name, network_scores = pseudo_network, {}
    else:
        raise DataError(f"network '{pseudo_network}'", None, f"not among {tuple(networks)}")
    log.info("pseudo-measurement network: %s (val scores %s)", net_name, network_scores)
    pseudo_net = networks[net_name]
    untuned = NetworkInformedFilter(name, ukf, pseudo_net)
    pseudo = {}
    for m in clean_val:
        out = untuned.pseudo_measurement(m.data, m.manoeuvre_id)
        pseudo[m.manoeuvre_id] = (out["beta_hat"].to_numpy(), out["beta_std"].to_numpy())
    val_data = pack(
        [(m.manoeuvre_id, m.data) for m in clean_val], ay_nl, tyre=combo.tyre, pseudo=pseudo
    )
    fusion = settings.fusion
    objective = FilterObjective(ukf.config, val_data, w_nl=float(fusion.cost_nl_weight))
    space = {k: (float(lo), float(hi)) for k, (lo, hi) in fusion.bounds.items()}
    bo = fusion.tsbo(seed)
    identity = {
        "fusion": to_params(fusion),
        "bo": dataclasses.asdict(bo),
        "network": net_name,
        "ukf": ukf.config.to_dict(),
        "val": val_data,
    }
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # optuna's experimental notices, once per ask
        tuned = tsbo(
            objective,
            space,
            bo,
            make_storage(None, study_dir / "fusion.log"),
            study_name(f"{name}-fusion", identity),
            tracker=tracker,
        )
    fused_config = ukf.config.with_tuned(tuned.best.params)
    fused = NetworkInformedFilter(
        name,
        SideslipFilter(fused_config, {"pseudo_network": net_name, "tuned_on": "val"}),
        pseudo_net,
    )
    # its covariance std, recalibrated on val (hybrids.NetworkInformedFilter says why)
    raw = [fused.fused(m.data, m.manoeuvre_id) for m in clean_val]
    residual = np.concatenate(
        [
            o["beta_hat"].to_numpy() - m.data["beta"].to_numpy()
            for o, m in zip(raw, clean_val, strict=True)
        ]
    )
    fused = fused.with_std_calibration(
        residual, np.concatenate([o["filter_beta_std"].to_numpy() for o in raw])
    )

    # ---- choose on the validation set, end to end as evaluate will run them
    candidates: dict[str, Hybrid] = {
        "ukf_informed_network": ukf_informed,
        "network_informed_ukf": fused,
    }
    scores = {c: val_scores(e, clean_val, ay_nl) for c, e in candidates.items()}
    ranking = {c: selection_score(s, KPIS) for c, s in scores.items()}
    choice = min(ranking, key=ranking.get)
    build = HybridBuild(
        name,
        combo.filter_name,
        candidates,
        scores,
        ranking,
        choice,
        net_name,
        network_scores,
        network_search,
        tuned,
        time.perf_counter() - start,
    )
    log.info(
        "%s: chose %s; val rmse %s, %.0f s",
        name,
        choice,
        {c: round(s["rmse"], 4) for c, s in scores.items()},
        build.seconds,
    )
    return build
