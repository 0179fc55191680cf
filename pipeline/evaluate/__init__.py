"""The evaluate stage's library side. ``evaluate_estimators`` is its whole job on the test set:
load what is available, score it (pipeline.scoring), bootstrap the KPIs and uncertainties, decide the paper's
claims and draw the figures, as one ``EvaluationResult`` that says its own reports
(pipeline.reporting.write writes them).

The modules, each importing only those above it:
    settings  EvaluateSettings: params.yaml's `evaluate:` section
    budget    budget_lines, wall_clock_caps: what findings.md's numbers rest on
    seeds     every seed of a searched network on the test set (seed_test_kpis)
    result    EvaluationResult and the reports it says of itself
    run       evaluate_estimators: one set of estimators (EstimatorSet), scored and summarised
    causal    evaluate_protocols: both protocols scored once, and their paired changes
"""
