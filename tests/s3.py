"""A real S3 API on 127.0.0.1 for the retrain tests: moto's server mode, one bucket, and the
environment under which DVC (dvc-s3), MLflow and boto3 use it."""

from __future__ import annotations

import contextlib
import logging
import socket
from collections.abc import Iterator
from dataclasses import dataclass


@dataclass(frozen=True)
class S3:
    endpoint: str
    bucket: str

    @property
    def env(self) -> dict[str, str]:
        """What a process needs to talk to this S3: boto's credentials and region (moto takes
        any), and MLflow's artifact-store endpoint."""
        return {
            "AWS_ACCESS_KEY_ID": "testing",
            "AWS_SECRET_ACCESS_KEY": "testing",
            "AWS_DEFAULT_REGION": "us-east-1",
            "MLFLOW_S3_ENDPOINT_URL": self.endpoint,
        }

    def keys(self, prefix: str) -> list[str]:
        import boto3

        client = boto3.client("s3", endpoint_url=self.endpoint, **_credentials(self.env))
        pages = client.get_paginator("list_objects_v2").paginate(Bucket=self.bucket, Prefix=prefix)
        return [obj["Key"] for page in pages for obj in page.get("Contents", [])]


def _credentials(env: dict[str, str]) -> dict[str, str]:
    return {
        "aws_access_key_id": env["AWS_ACCESS_KEY_ID"],
        "aws_secret_access_key": env["AWS_SECRET_ACCESS_KEY"],
        "region_name": env["AWS_DEFAULT_REGION"],
    }


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@contextlib.contextmanager
def s3_server(bucket: str | None = None) -> Iterator[S3]:
    """moto's S3 server on a free port of 127.0.0.1 with `bucket` created (None: a name of its
    own); stopped on exit. moto keeps its buckets in process-global state, so a server started
    later in the same pytest worker would see an earlier one's objects under a shared name: a
    DVC remote that should be empty then holds another test's files."""
    import secrets

    import boto3
    from moto.server import ThreadedMotoServer

    bucket = bucket or f"sideslip-test-{secrets.token_hex(4)}"

    logging.getLogger("werkzeug").setLevel(logging.ERROR)  # a line per request otherwise
    port = _free_port()
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    try:
        s3 = S3(endpoint=f"http://127.0.0.1:{port}", bucket=bucket)
        client = boto3.client("s3", endpoint_url=s3.endpoint, **_credentials(s3.env))
        client.create_bucket(Bucket=bucket)
        yield s3
    finally:
        server.stop()
