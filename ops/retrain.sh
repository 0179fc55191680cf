#!/usr/bin/env bash
# Scheduled retraining, the same steps on CI and on a workstation (`make retrain`):
#   refresh the data (optional); stop there when no stage has to run (an unchanged week pulls
#   nothing); pull the champion's models; dvc repro --pull --allow-missing (only what a stage
#   that runs reads comes from the remote); the regression gate against the baseline revision;
#   push data, models and the run cache, commit what changed on a new branch, and write the
#   pull request's body (the KPI and params diffs, the gate's table, the key plots).
#
# Environment:
#   DVC_REMOTE           URL (s3://bucket/prefix) or local directory of the DVC remote
#                        (default: the configured default remote; none: nothing pulled or pushed)
#   DVC_REMOTE_ENDPOINT  the S3 API's endpoint for an S3-compatible store other than AWS (MinIO,
#                        moto in the tests); credentials come from AWS_ACCESS_KEY_ID /
#                        AWS_SECRET_ACCESS_KEY (and AWS_DEFAULT_REGION) as boto reads them
#   DATA_REFRESH         a shell command run after the pull and before repro that brings in new
#                        data and leaves it DVC-tracked, e.g. `dvc update data/raw/fleet.dvc`
#                        (an imported data set); changed .dvc files (and params.yaml, for a
#                        refresh that resizes the simulated campaign) are committed with dvc.lock
#   BASELINE_REV         the revision whose reports/metrics.json is the baseline (default: HEAD)
#   RETRAIN_BRANCH       the branch to commit on (default: retrain/<UTC timestamp>)
#   RETRAIN_OUT          where the pull request's body goes (default: .retrain/, git-ignored)
#   PLOTS_URL            the URL prefix the body's images link to; the retrain commit's SHA and
#                        the file's path are appended, so that the images outlive the branch
#                        (the workflow passes https://github.com/<repo>/raw; a pull request's
#                        head commit stays reachable after its branch is deleted)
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
# the models the gate pairs against: every stage output under models/ that dvc.yaml declares
champion_models() {
  "$PYTHON" -c 'import yaml; lock = yaml.safe_load(open("dvc.lock"))
outs = {o["path"] for s in lock["stages"].values() for o in s.get("outs", [])}
print("\n".join(sorted(p for p in outs if p.startswith("models/"))))'
}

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
    # nothing is pulled up front: `dvc repro --pull --allow-missing` below fetches only what a
    # stage that has to run reads, so an unchanged week transfers next to nothing
    say "the remote $where holds data: pulling only what the stages that run need"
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

# which stages this week has to run, told from dvc status before anything is pulled (missing
# data is not a change; log_results, always changed, only logs): none means the week changed
# nothing (ops/changed_stages.py)
if [ -n "$REMOTE" ] && [ -z "$FIRST" ]; then
  to_run=$("$PYTHON" ops/changed_stages.py)
  if [ -z "$to_run" ]; then
    say "nothing changed since the last pushed run: no stage to run, nothing pulled, nothing gated"
    echo 0 > "$OUT/gate_status"
    exit 0
  fi
  say "changed: $(tr '\n' ' ' <<<"$to_run")(and the stages after them)"
  # the champion's models (the checked-out dvc.lock's: the baseline revision's, as the workflow
  # runs it), before repro replaces them: the gate scores them on the new test set (a paired
  # comparison, pipeline/gate.py)
  "$DVC" pull --allow-missing $(champion_models)
fi
rm -rf "$OUT/champion_models"
if [ -d models ]; then
  cp -r models "$OUT/champion_models"
fi

say "dvc repro"
# --pull: an unchanged stage's outputs that a changed one reads come from the remote (or its
# run cache) instead of being rebuilt; --allow-missing: an unchanged stage whose outputs are
# not needed is skipped, not pulled
if [ -n "$REMOTE" ] && [ -z "$FIRST" ]; then
  "$DVC" repro --pull --allow-missing
else
  "$DVC" repro
fi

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
  if [ -d "$OUT/champion_models" ]; then
    champion=(--baseline-models "$OUT/champion_models")
    # the test manoeuvres the champion is scored on: there already when evaluate reran
    [ -n "$REMOTE" ] && "$DVC" pull --allow-missing data/split.json data/clean
  fi
  rm -f reports/gate.md
  "$PYTHON" -m stages.gate --baseline "$BASELINE_REV" "${champion[@]}" || GATE=$?
  # exit 1 with its table is a regression; any other exit, or 1 without the table (Python's
  # own exit code for an uncaught error), is the gate failing, never a verdict
  if { [ "$GATE" -ne 0 ] && [ "$GATE" -ne 1 ]; } || { [ "$GATE" -eq 1 ] && [ ! -s reports/gate.md ]; }; then
    say "the gate itself failed (exit $GATE)" >&2
    exit "$(( GATE == 1 ? 2 : GATE ))"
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
} > "$OUT/pr_body.md"

# the body's key plots, linked at commit $1 (the retrain's; none: local paths)
key_plots() {
  echo "## Key plots"
  echo
  for plot in fig6 fig7 fig10 fig11_intervals calibration; do
    f=reports/plots/evaluate/$plot.png
    [ -f "$f" ] || continue
    if [ -n "${PLOTS_URL:-}" ] && [ -n "$1" ]; then
      echo "![$plot](${PLOTS_URL%/}/$1/$f)"
    else
      echo "- $f"
    fi
  done
  echo
}

# what a clone needs besides the DVC remote: dvc.lock, the uncached reports, refreshed .dvc
# files. Wall-clock figures are set aside (git-ignored), so an unchanged run stages nothing.
git add dvc.lock reports
git add -u -- params.yaml
git ls-files -z --modified --others --exclude-standard -- '*.dvc' '.gitignore' '*/.gitignore' |
  xargs -0 -r git add --
if git diff --cached --quiet; then
  key_plots "" >> "$OUT/pr_body.md"
  say "nothing changed: no commit, no branch"
  exit "$GATE"
fi
git checkout -q -b "$BRANCH"
git -c user.name="${GIT_AUTHOR_NAME:-sideslip-retrain}" \
  -c user.email="${GIT_AUTHOR_EMAIL:-retrain@localhost}" \
  commit -q -m "retrain: dvc.lock, metrics and reports from the scheduled run" \
  -m "$(sed -n '/^## KPIs/,/^## Params/p' "$OUT/pr_body.md" | sed '1d;$d')"
echo "$BRANCH" > "$OUT/branch"
key_plots "$(git rev-parse HEAD)" >> "$OUT/pr_body.md"
say "committed on branch $BRANCH; the pull request's body is $OUT/pr_body.md"
if [ "$GATE" -ne 0 ]; then
  say "the regression gate failed: pushed and committed all the same, the body says so"
fi
exit "$GATE"
