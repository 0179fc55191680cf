# The champion is earned at the merge: when a retrain's pull request lands on main (its
# reports change), `champion` of each registered model (one per input signature and protocol)
# moves to the version that retrain's log_results chose on validation (`challenger`), found by
# the digest of the merged reports (stages/promote.py). Nothing else moves it; a rollback is
# `python -m stages.promote --rollback MODEL VERSION` (docs/runbook.md).
#
# Needs the team's tracking server (secret MLFLOW_TRACKING_URI, with MLFLOW_TRACKING_USERNAME
# and MLFLOW_TRACKING_PASSWORD where it has a login): without it there is no registry to move.
name: promote

on:
  push:
    branches: [main]
    paths:
      - reports/metrics.json
      - reports/causal_eval/metrics.json

permissions:
  contents: read

concurrency:
  group: promote
  cancel-in-progress: false

jobs:
  promote:
    runs-on: ubuntu-latest
    timeout-minutes: 30
    env:
      MLFLOW_TRACKING_URI: ${{ secrets.MLFLOW_TRACKING_URI }}
      MLFLOW_TRACKING_USERNAME: ${{ secrets.MLFLOW_TRACKING_USERNAME }}
      MLFLOW_TRACKING_PASSWORD: ${{ secrets.MLFLOW_TRACKING_PASSWORD }}
    steps:
      - uses: actions/checkout@v5

      - name: A tracking server to move the aliases on
        id: server
        run: |
          if [ -z "$MLFLOW_TRACKING_URI" ]; then
            echo "::notice::no MLFLOW_TRACKING_URI secret: no registry to move champion on"
            echo "skip=true" >> "$GITHUB_OUTPUT"
          fi

      - uses: actions/setup-python@v6
        if: steps.server.outputs.skip != 'true'
        with:
          python-version: "3.11"
          cache: pip
          cache-dependency-path: |
            constraints.txt
            pyproject.toml

      - name: Install torch's CPU build, then the project (the README's command)
        if: steps.server.outputs.skip != 'true'
        run: |
          python -m venv .venv
          torch_pin=$(grep -E '^torch==' constraints.txt)
          .venv/bin/python -m pip install --quiet --upgrade pip
          .venv/bin/python -m pip install --quiet --index-url https://download.pytorch.org/whl/cpu "$torch_pin"
          make install

      - name: Champion to the merged evaluation's challengers
        if: steps.server.outputs.skip != 'true'
        run: .venv/bin/python -m stages.promote
