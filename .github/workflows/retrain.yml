# Scheduled retraining: the same steps as `make retrain`, then a pull request whose body is
# the KPI diff. The DVC remote comes from the DVC_REMOTE secret (e.g. s3://bucket/sideslip,
# with its credentials in the usual environment variables of that storage).
name: retrain

on:
  schedule:
    - cron: "17 3 * * 1"   # Mondays, 03:17 UTC
  workflow_dispatch:

permissions:
  contents: write
  pull-requests: write

concurrency:
  group: retrain
  cancel-in-progress: false

jobs:
  retrain:
    runs-on: ubuntu-latest
    timeout-minutes: 120
    steps:
      - uses: actions/checkout@v5
        with:
          fetch-depth: 0

      - uses: actions/setup-python@v6
        with:
          python-version: "3.11"

      - name: Install (the README's command sets up .venv)
        run: make install

      - name: Pull, repro, gate, push, commit
        id: retrain
        env:
          DVC_REMOTE: ${{ secrets.DVC_REMOTE }}
          AWS_ACCESS_KEY_ID: ${{ secrets.AWS_ACCESS_KEY_ID }}
          AWS_SECRET_ACCESS_KEY: ${{ secrets.AWS_SECRET_ACCESS_KEY }}
          BASELINE_REV: ${{ github.sha }}
          RETRAIN_BRANCH: retrain/${{ github.run_id }}
          GIT_AUTHOR_NAME: github-actions[bot]
          GIT_AUTHOR_EMAIL: github-actions[bot]@users.noreply.github.com
        run: |
          make retrain
          echo "branch=retrain/${{ github.run_id }}" >> "$GITHUB_OUTPUT"

      - name: Open the pull request
        env:
          GH_TOKEN: ${{ secrets.GITHUB_TOKEN }}
          BRANCH: ${{ steps.retrain.outputs.branch }}
        run: |
          if git rev-parse --verify --quiet "$BRANCH" >/dev/null; then
            git push origin "$BRANCH"
            gh pr create --base "${{ github.ref_name }}" --head "$BRANCH" \
              --title "Scheduled retrain ${{ github.run_id }}" --body-file reports/metrics_diff.md
          else
            echo "nothing changed: no pull request"
          fi

      - name: Keep the reports
        if: always()
        uses: actions/upload-artifact@v6
        with:
          name: reports
          path: reports/
