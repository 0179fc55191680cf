"""The PostgreSQL server of the tests of distributed tuning and the MLflow tracking server.

Tests that need it skip with a clear reason when none is reachable; REQUIRE_POSTGRES=1 (set by
.ci/run) turns that skip into a failure, so CI can never pass without having run them.
"""

from __future__ import annotations

import contextlib
import os
import uuid
from collections.abc import Iterator

import pytest

HOST = os.environ.get("PGHOST", "127.0.0.1")
PORT = int(os.environ.get("PGPORT", "5432"))
USER = os.environ.get("PGUSER", "postgres")
ADMIN_DB = os.environ.get("PGDATABASE", "test")


def _connect(dbname: str):
    import psycopg2

    return psycopg2.connect(host=HOST, port=PORT, user=USER, dbname=dbname, connect_timeout=3)


def require_postgres() -> None:
    try:
        _connect(ADMIN_DB).close()
    except Exception as err:  # any failure to connect means: no server for us
        reason = f"no PostgreSQL at {USER}@{HOST}:{PORT}/{ADMIN_DB}: {err}"
        if os.environ.get("REQUIRE_POSTGRES") == "1":
            pytest.fail(f"REQUIRE_POSTGRES=1 but {reason}")
        pytest.skip(reason)


@contextlib.contextmanager
def scratch_database() -> Iterator[str]:
    """A fresh database for one test, dropped afterwards; yields its SQLAlchemy URL."""
    require_postgres()
    name = f"sideslip_{uuid.uuid4().hex[:12]}"
    admin = _connect(ADMIN_DB)
    admin.autocommit = True
    with admin.cursor() as cur:
        cur.execute(f'CREATE DATABASE "{name}"')
    try:
        yield f"postgresql+psycopg2://{USER}@{HOST}:{PORT}/{name}"
    finally:
        with admin.cursor() as cur:
            cur.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')
        admin.close()
