# The README's test command on every push and pull request, on a fresh runner, with PostgreSQL
# as a service container: the distributed-tuning and tracking-server tests (`postgres` marker)
# run here, and REQUIRE_POSTGRES=1 turns their skip into a failure (as .ci/run does).
name: test

on:
  push:
  pull_request:
  workflow_dispatch:

permissions:
  contents: read

# a newer push to the same branch or pull request supersedes the run in progress
concurrency:
  group: test-${{ github.workflow }}-${{ github.event.pull_request.number || github.ref }}
  cancel-in-progress: true

jobs:
  test:
    runs-on: ubuntu-latest
    timeout-minutes: 90
    services:
      postgres:
        image: postgres:16
        env:
          POSTGRES_USER: postgres
          POSTGRES_DB: test
          POSTGRES_HOST_AUTH_METHOD: trust
        ports:
          - 5432:5432
        options: >-
          --health-cmd "pg_isready -U postgres -d test"
          --health-interval 5s
          --health-timeout 5s
          --health-retries 10
    env:
      REQUIRE_POSTGRES: "1"
      PGHOST: 127.0.0.1
      PGPORT: "5432"
      PGUSER: postgres
      PGDATABASE: test
    steps:
      - uses: actions/checkout@v5

      - uses: actions/setup-python@v6
        with:
          python-version: "3.11"
          cache: pip
          cache-dependency-path: |
            constraints.txt
            pyproject.toml

      # the same as in retrain.yml: the default index's torch is the multi-GB CUDA build
      - name: Install torch's CPU build
        run: |
          python -m venv .venv
          torch_pin=$(grep -E '^torch==' constraints.txt)
          .venv/bin/python -m pip install --quiet --upgrade pip
          .venv/bin/python -m pip install --quiet --index-url https://download.pytorch.org/whl/cpu "$torch_pin"

      - name: make test (the README's command; it installs the rest)
        run: make test

      - name: make test-scenarios (the end-to-end scenarios beyond the smoke run)
        run: make test-scenarios
