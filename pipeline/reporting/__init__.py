"""What a reader sees of the evaluation: the paper's numbers and estimator groups (paper), the
markdown tables (tables; the cells they share in cells, Table 3 in hybrid_tables, the others in
uncertainty_tables, powered_tables, truth_tables and robust_tables), the paper's claims and
their verdicts (claims, findings), the figures and their data (figures), and the one module
that writes them to disk (write)."""
