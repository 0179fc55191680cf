#!/usr/bin/env bash
# Scheduled retraining, the same steps on CI and on a workstation (`make retrain`):
#   pull data, models and the run cache from the DVC remote, refresh the data (optional),
#   dvc repro, the regression gate against the baseline revision, push data, models and the
#   run cache, commit what changed on a new branch, and write the pull request's body (the KPI
#   and params diffs, the gate's table, the key plots).
#
# Environment:
#   DVC_REMOTE           URL (s3://bucket/prefix) or local directory of the DVC remote
#                        (default: the configured default remote; none: nothing pulled or pushed)
#   DVC_REMOTE_ENDPOINT  the S3 API's endpoint for an S3-compatible store other than AWS (MinIO,
#                        moto in the tests); credentials come from AWS_ACCESS_KEY_ID /
#                        AWS_SECRET_ACCESS_KEY (and AWS_DEFAULT_REGION) as boto reads them
#   DATA_REFRESH         a shell command run after the pull and before repro that brings in new
#                        data and leaves it DVC-tracked, e.g. `dvc update data/raw/fleet.dvc`
#                        (an imported data set); changed .dvc files are committed with dvc.lock
#   BASELINE_REV         the revision whose reports/metrics.json is the baseline (default: HEAD)
#   RETRAIN_BRANCH       the branch to commit on (default: retrain/<UTC timestamp>)
#   RETRAIN_OUT          where the pull request's body goes (default: .retrain/, git-ignored)
#   PLOTS_URL            the URL prefix the body's images link to, the branch's files on the
#                        forge (the workflow passes https://github.com/<repo>/raw/<branch>)
#   MLFLOW_TRACKING_URI  the tracking server (default: mlflow.db in the repository)
#   DVC                  the dvc executable (default: .venv/bin/dvc)
#
# Exit codes: the failing step's (a pull that fails against a remote that holds something, a
# failed push); 1 when the gate found a regression, after the push, the commit and the body
# (marked failing; .retrain/gate_status holds the gate's code); a run that changes nothing
# commits nothing.
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"

DVC=${DVC:-.venv/bin/dvc}
PYTHON=${PYTHON:-$(dirname "$DVC")/python}
BASELINE_REV=${BASELINE_REV:-HEAD}
BRANCH=${RETRAIN_BRANCH:-retrain/$(date -u +%Y%m%d-%H%M%S)}
OUT=${RETRAIN_OUT:-.retrain}
say() { printf '[retrain] %s\n' "$*"; }
is_url() { [[ "$1" == *://* ]]; }

# an empty secret or variable reaches the environment as "": that means the default, not a
# URI named "" (boto3 raises "Invalid endpoint" on endpoint_url="", so an empty
# MLFLOW_S3_ENDPOINT_URL failed every run that logs to AWS S3 itself)
for name in MLFLOW_TRACKING_URI MLFLOW_S3_ENDPOINT_URL AWS_ENDPOINT_URL; do
  [ -n "${!name:-}" ] || unset "$name"
done
mkdir -p "$OUT"
rm -f "$OUT/branch"

if [ -n "${DVC_REMOTE:-}" ]; then
  # a local directory is created (DVC does not); a URL is left to its storage
  is_url "$DVC_REMOTE" || mkdir -p "$DVC_REMOTE"
  "$DVC" remote add --local --force --default storage "$DVC_REMOTE"
  if [ -n "${DVC_REMOTE_ENDPOINT:-}" ]; then
    "$DVC" remote modify --local storage endpointurl "$DVC_REMOTE_ENDPOINT"
  fi
fi
# the pull is skipped only on a remote that holds nothing (a first run against it), detected
# by listing it through DVC (ops/remote_state.py), never because the pull failed
REMOTE=yes
FIRST=
if ! state=$("$PYTHON" ops/remote_state.py); then
  say "cannot list the DVC remote: $state" >&2
  exit 1
fi
where=${state#* }
case ${state%% *} in
  empty)
    say "the remote $where is empty: a first run against it, nothing to pull"
    FIRST=yes
    ;;
  data)
    say "pulling data, models and the run cache from $where"
    # --allow-missing: outputs of this dvc.lock that were never pushed are rebuilt by repro;
    # any other failure (access, network, a missing dvc-s3) ends the run here
    "$DVC" pull --run-cache --allow-missing
    ;;
  none)
    REMOTE=
    say "no DVC remote configured: running from scratch, nothing will be pushed"
    ;;
  *)
    say "ops/remote_state.py said '$state'" >&2
    exit 1
    ;;
esac

if [ -n "${DATA_REFRESH:-}" ]; then
  say "refreshing the data: $DATA_REFRESH"
  bash -c "$DATA_REFRESH"
fi

# the champion's models, as pulled for $BASELINE_REV, before repro replaces them: the gate
# scores them on the new test set (a paired comparison, pipeline/gate.py)
rm -rf "$OUT/champion_models"
if [ -d models ]; then
  cp -r models "$OUT/champion_models"
fi

say "dvc repro"
"$DVC" repro

# a failing gate still pushes, commits and writes the body (marked failing): no run is lost;
# the script's exit code is the gate's
GATE=0
if [ -n "$FIRST" ]; then
  # the committed reports were made elsewhere (a developer's machine), with models the remote
  # never held: this run becomes the baseline the next one is gated against
  say "first run against an empty remote: no champion to gate against, this run is the baseline"
  echo "First run against an empty remote: this run sets the baseline; nothing was gated." \
    > reports/gate.md
elif git cat-file -e "$BASELINE_REV:reports/metrics.json" 2>/dev/null; then
  say "regression gate against $BASELINE_REV"
  champion=()
  [ -d "$OUT/champion_models" ] && champion=(--baseline-models "$OUT/champion_models")
  "$PYTHON" -m stages.gate --baseline "$BASELINE_REV" "${champion[@]}" || GATE=$?
  if [ "$GATE" -ne 0 ] && [ "$GATE" -ne 1 ]; then
    say "the gate itself failed (exit $GATE)" >&2
    exit "$GATE"
  fi
else
  say "no reports/metrics.json at $BASELINE_REV: first run, the gate has no baseline"
  echo "No reports/metrics.json at $BASELINE_REV: no baseline to gate against." > reports/gate.md
fi
echo "$GATE" > "$OUT/gate_status"

if [ -n "$REMOTE" ]; then
  say "pushing data, models and the run cache"
  "$DVC" push --run-cache
fi

# the pull request's body: what the KPIs and params did, the gate's verdict, the key plots
{
  if [ "$GATE" -ne 0 ]; then
    echo "> **The regression gate failed**: at least one KPI is worse than the champion beyond"
    echo "> its retraining noise (table below). Do not merge without reading it."
    echo
  fi
  echo "## KPIs against $BASELINE_REV"
  echo
  kpis=$("$DVC" metrics diff --md "$BASELINE_REV" || true)
  echo "${kpis:-No KPI changed.}"
  echo
  echo "## Params against $BASELINE_REV"
  echo
  params=$("$DVC" params diff --md "$BASELINE_REV" || true)
  echo "${params:-No params changed.}"
  echo
  echo "## Regression gate"
  echo
  cat reports/gate.md
  echo
  echo "## Key plots"
  echo
  for plot in fig6 fig7 fig10 fig11_intervals calibration; do
    f=reports/plots/evaluate/$plot.png
    [ -f "$f" ] || continue
    if [ -n "${PLOTS_URL:-}" ]; then echo "![$plot](${PLOTS_URL%/}/$f)"; else echo "- $f"; fi
  done
  echo
} > "$OUT/pr_body.md"

# what a clone needs besides the DVC remote: dvc.lock, the uncached reports, refreshed .dvc
# files. Wall-clock figures are set aside (git-ignored), so an unchanged run stages nothing.
git add dvc.lock reports
git ls-files -z --modified --others --exclude-standard -- '*.dvc' '.gitignore' '*/.gitignore' |
  xargs -0 -r git add --
if git diff --cached --quiet; then
  say "nothing changed: no commit, no branch"
  exit "$GATE"
fi
git checkout -q -b "$BRANCH"
git -c user.name="${GIT_AUTHOR_NAME:-sideslip-retrain}" \
  -c user.email="${GIT_AUTHOR_EMAIL:-retrain@localhost}" \
  commit -q -m "retrain: dvc.lock, metrics and reports from the scheduled run" \
  -m "$(sed -n '/^## KPIs/,/^## Params/p' "$OUT/pr_body.md" | sed '1d;$d')"
echo "$BRANCH" > "$OUT/branch"
say "committed on branch $BRANCH; the pull request's body is $OUT/pr_body.md"
if [ "$GATE" -ne 0 ]; then
  say "the regression gate failed: pushed and committed all the same, the body says so"
fi
exit "$GATE"
