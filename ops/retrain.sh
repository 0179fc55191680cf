#!/usr/bin/env bash
# Scheduled retraining, the same steps on CI and on a workstation (`make retrain`):
#   pull data and models from the DVC remote, dvc repro, the regression gate against the
#   baseline revision, push data and models, commit dvc.lock and the metrics on a new branch,
#   and write the KPI diff that becomes the pull request's body.
#
# Environment:
#   DVC_REMOTE      URL or local directory of the DVC remote (default: the configured one)
#   BASELINE_REV    the revision whose reports/metrics.json is the baseline (default: HEAD)
#   RETRAIN_BRANCH  the branch to commit on (default: retrain/<UTC timestamp>)
#   DVC             the dvc executable (default: .venv/bin/dvc)
set -euo pipefail
cd "$(git rev-parse --show-toplevel)"

DVC=${DVC:-.venv/bin/dvc}
PYTHON=${PYTHON:-$(dirname "$DVC")/python}
BASELINE_REV=${BASELINE_REV:-HEAD}
BRANCH=${RETRAIN_BRANCH:-retrain/$(date -u +%Y%m%d-%H%M%S)}
say() { printf '[retrain] %s\n' "$*"; }

if [ -n "${DVC_REMOTE:-}" ]; then
  mkdir -p "$DVC_REMOTE" 2>/dev/null || true  # a local directory remote; a URL is left alone
  "$DVC" remote add --local --force --default storage "$DVC_REMOTE"
fi
if "$DVC" remote list | grep -q .; then
  say "pulling what the remote has for this dvc.lock"
  "$DVC" pull --allow-missing || say "nothing to pull yet (first run against this remote)"
else
  say "no DVC remote configured: running from scratch, nothing will be pushed"
fi

say "dvc repro"
"$DVC" repro

if git cat-file -e "$BASELINE_REV:reports/metrics.json" 2>/dev/null; then
  say "regression gate against $BASELINE_REV"
  "$PYTHON" -m stages.gate --baseline "$BASELINE_REV"
else
  say "no reports/metrics.json at $BASELINE_REV: first run, the gate has no baseline"
fi

if "$DVC" remote list | grep -q .; then
  say "pushing data and models"
  "$DVC" push
fi

"$DVC" metrics diff --md "$BASELINE_REV" > reports/metrics_diff.md || true
git checkout -q -b "$BRANCH"
git add dvc.lock
for f in reports/metrics.json reports/kpi_tables.md reports/dataset.json; do
  [ -f "$f" ] && git add -f "$f"
done
if git diff --cached --quiet; then
  say "nothing changed: no commit"
else
  git -c user.name="${GIT_AUTHOR_NAME:-sideslip-retrain}" -c user.email="${GIT_AUTHOR_EMAIL:-retrain@localhost}" \
    commit -q -m "retrain: dvc.lock and metrics from the scheduled run" -m "$(cat reports/metrics_diff.md)"
  say "committed on branch $BRANCH"
fi
say "KPI diff against $BASELINE_REV in reports/metrics_diff.md"
