# Scheduled retraining: `make retrain` (ops/retrain.sh: refresh the data, stop when no stage
# has to run, repro pulling only what the stages that run read, regression gate, push) on a GitHub runner, then a pull request whose body holds
# the KPI and params diffs, the gate's table and the key plots. A run that changes nothing
# opens no pull request.
#
# The repository provides (Settings -> Secrets and variables -> Actions):
#   secrets    DVC_REMOTE                 the DVC remote, e.g. s3://bucket/sideslip
#              AWS_ACCESS_KEY_ID          its credentials (and MLflow's S3 artifact store's)
#              AWS_SECRET_ACCESS_KEY
#              MLFLOW_TRACKING_URI        optional: the team's tracking server; without it the
#                                         runs go to mlflow.db, kept as the run's artifact
#              MLFLOW_TRACKING_USERNAME   optional: the server's basic-auth login
#              MLFLOW_TRACKING_PASSWORD
#              RETRAIN_TOKEN              optional: a token (contents + pull requests: write)
#                                         that pushes the branch and opens the pull request, so
#                                         that the tests workflow runs on it; GITHUB_TOKEN's
#                                         pull requests trigger no workflow
#   variables  AWS_DEFAULT_REGION         the bucket's region (default us-east-1)
#              DVC_REMOTE_ENDPOINT        optional: an S3-compatible store's endpoint (MinIO)
#              MLFLOW_S3_ENDPOINT_URL     optional: the same for MLflow's artifact store
#              DATA_REFRESH               optional: the data-refresh command (see below)
# and, for GITHUB_TOKEN to open the pull request: Settings -> Actions -> General -> Workflow
# permissions -> "Allow GitHub Actions to create and approve pull requests".
name: retrain

on:
  schedule:
    - cron: "17 3 * * 1"   # Mondays, 03:17 UTC
  workflow_dispatch:
    inputs:
      data_refresh:
        description: >-
          Shell command that brings in new data before repro and leaves it DVC-tracked, e.g.
          `dvc update data/raw/fleet.dvc` (default: the DATA_REFRESH variable; empty: none)
        required: false
        default: ""

permissions:
  contents: write
  pull-requests: write

# one retrain at a time: two would race on the remote and open duplicate pull requests
concurrency:
  group: retrain-${{ github.ref }}
  cancel-in-progress: false

jobs:
  retrain:
    runs-on: ubuntu-latest
    timeout-minutes: 120
    env:
      AWS_ACCESS_KEY_ID: ${{ secrets.AWS_ACCESS_KEY_ID }}
      AWS_SECRET_ACCESS_KEY: ${{ secrets.AWS_SECRET_ACCESS_KEY }}
      AWS_DEFAULT_REGION: ${{ vars.AWS_DEFAULT_REGION || 'us-east-1' }}
    steps:
      - uses: actions/checkout@v5
        with:
          fetch-depth: 0
          token: ${{ secrets.RETRAIN_TOKEN || github.token }}

      - uses: actions/setup-python@v6
        with:
          python-version: "3.11"
          cache: pip
          cache-dependency-path: |
            constraints.txt
            pyproject.toml

      - name: Install torch's CPU build (the default index has the multi-GB CUDA one)
        run: |
          python -m venv .venv
          torch_pin=$(grep -E '^torch==' constraints.txt)
          .venv/bin/python -m pip install --quiet --upgrade pip
          .venv/bin/python -m pip install --quiet --index-url https://download.pytorch.org/whl/cpu "$torch_pin"

      - name: Install (the README's command; torch's pin is met by the CPU build)
        run: make install

      - name: MLflow tracking server, when the repository has one
        env:
          MLFLOW_TRACKING_URI: ${{ secrets.MLFLOW_TRACKING_URI }}
          MLFLOW_TRACKING_USERNAME: ${{ secrets.MLFLOW_TRACKING_USERNAME }}
          MLFLOW_TRACKING_PASSWORD: ${{ secrets.MLFLOW_TRACKING_PASSWORD }}
          S3_ENDPOINT: ${{ vars.MLFLOW_S3_ENDPOINT_URL }}
        run: |
          # only when set: an empty MLFLOW_S3_ENDPOINT_URL makes boto3 raise "Invalid endpoint"
          [ -z "$S3_ENDPOINT" ] || echo "MLFLOW_S3_ENDPOINT_URL=$S3_ENDPOINT" >> "$GITHUB_ENV"
          if [ -n "$MLFLOW_TRACKING_URI" ]; then
            {
              echo "MLFLOW_TRACKING_URI=$MLFLOW_TRACKING_URI"
              [ -z "$MLFLOW_TRACKING_USERNAME" ] || echo "MLFLOW_TRACKING_USERNAME=$MLFLOW_TRACKING_USERNAME"
              [ -z "$MLFLOW_TRACKING_PASSWORD" ] || echo "MLFLOW_TRACKING_PASSWORD=$MLFLOW_TRACKING_PASSWORD"
            } >> "$GITHUB_ENV"
          else
            echo "no MLFLOW_TRACKING_URI secret: the runs go to mlflow.db, kept as the run's artifact"
          fi

      - name: Pull, refresh, repro, gate, push, commit
        id: retrain
        env:
          DVC_REMOTE: ${{ secrets.DVC_REMOTE }}
          DVC_REMOTE_ENDPOINT: ${{ vars.DVC_REMOTE_ENDPOINT }}
          DATA_REFRESH: ${{ inputs.data_refresh || vars.DATA_REFRESH }}
          BASELINE_REV: ${{ github.sha }}
          RETRAIN_BRANCH: retrain/${{ github.run_id }}
          # the body's images link to the retrain commit itself (ops/retrain.sh appends its
          # SHA), which the pull request's head ref keeps after the branch is deleted
          PLOTS_URL: ${{ github.server_url }}/${{ github.repository }}/raw
          GIT_AUTHOR_NAME: github-actions[bot]
          GIT_AUTHOR_EMAIL: 41898282+github-actions[bot]@users.noreply.github.com
        run: |
          if [ -z "$DVC_REMOTE" ]; then
            echo "::error::the DVC_REMOTE secret is not set: the run would rebuild everything and keep nothing"
            exit 1
          fi
          # a failing gate (exit 1) has still pushed and committed: open its pull request,
          # marked failing, and fail the job after that
          rc=0
          make retrain || rc=$?
          if [ -f .retrain/branch ]; then
            echo "branch=$(cat .retrain/branch)" >> "$GITHUB_OUTPUT"
          fi
          echo "gate=$(cat .retrain/gate_status 2>/dev/null || echo 0)" >> "$GITHUB_OUTPUT"
          exit "$rc"

      - name: All plots against the baseline
        if: ${{ !cancelled() && steps.retrain.outputs.branch != '' }}
        run: .venv/bin/dvc plots diff "${{ github.sha }}" -o .retrain/plots

      - name: Open the pull request
        if: ${{ !cancelled() && steps.retrain.outputs.branch != '' }}
        env:
          GH_TOKEN: ${{ secrets.RETRAIN_TOKEN || github.token }}
          BRANCH: ${{ steps.retrain.outputs.branch }}
          BASE: ${{ github.ref_name }}
          GATE: ${{ steps.retrain.outputs.gate }}
        run: |
          title="Scheduled retrain ${{ github.run_id }}"
          [ "$GATE" = "0" ] || title="[gate failed] $title"
          git push origin "$BRANCH"
          gh pr create --base "$BASE" --head "$BRANCH" --title "$title" --body-file .retrain/pr_body.md

      - name: Keep the reports, the plots and the tracking store
        if: always()
        uses: actions/upload-artifact@v6
        with:
          name: retrain-${{ github.run_id }}
          include-hidden-files: true
          if-no-files-found: warn
          path: |
            reports/
            .retrain/
            !.retrain/champion_models/
            mlflow.db
            mlruns/
