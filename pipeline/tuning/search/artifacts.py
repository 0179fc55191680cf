"""The trials' artifact store (the study folder, or S3 through boto3) and the upload and
download of a trial's network through it."""

from __future__ import annotations

import shutil
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import optuna

from pipeline.estimators.networks import TrainedNetwork, save_network


class PrefixedArtifactStore:
    """An artifact store whose artifacts live under a key prefix (s3://bucket/prefix/...)."""

    def __init__(self, store: Any, prefix: str) -> None:
        self.store = store
        self.prefix = prefix.strip("/")

    def _key(self, artifact_id: str) -> str:
        return f"{self.prefix}/{artifact_id}"

    def open_reader(self, artifact_id: str) -> Any:
        return self.store.open_reader(self._key(artifact_id))

    def write(self, artifact_id: str, content_body: Any) -> None:
        self.store.write(self._key(artifact_id), content_body)

    def remove(self, artifact_id: str) -> None:
        self.store.remove(self._key(artifact_id))


def make_artifact_store(url: str | None, folder: str | Path) -> Any:
    """Where the trials' networks go: `folder` (None), or an S3 bucket (s3://bucket[/prefix];
    boto3 finds the endpoint in AWS_ENDPOINT_URL and the credentials as usual), so that
    search workers need no shared file system."""
    if url is None:
        Path(folder).mkdir(parents=True, exist_ok=True)
        return optuna.artifacts.FileSystemArtifactStore(str(folder))
    if not url.startswith("s3://"):
        raise ValueError(f"artifact store '{url}' is neither None nor s3://bucket[/prefix]")
    import boto3

    bucket, _, prefix = url.removeprefix("s3://").partition("/")
    store = optuna.artifacts.Boto3ArtifactStore(bucket, client=boto3.client("s3"))
    return PrefixedArtifactStore(store, prefix) if prefix.strip("/") else store


def upload_network(store: Any, trial: optuna.Trial, network: TrainedNetwork) -> dict[str, str]:
    """The network's files as artifacts of `trial`: file name -> artifact id."""
    with tempfile.TemporaryDirectory() as tmp, warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        folder = save_network(network, Path(tmp) / "network")
        return {
            path.name: optuna.artifacts.upload_artifact(
                artifact_store=store, file_path=str(path), study_or_trial=trial
            )
            for path in sorted(folder.iterdir())
        }


def download_network(store: Any, artifacts: Mapping[str, str], folder: str | Path) -> Path:
    """A network folder from its artifacts (upload_network), replacing `folder`."""
    folder = Path(folder)
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    for file_name, artifact_id in artifacts.items():
        optuna.artifacts.download_artifact(
            artifact_store=store, file_path=str(folder / file_name), artifact_id=artifact_id
        )
    return folder
