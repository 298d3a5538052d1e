"""Evaluation (the paper's Monte Carlo protocol) and reporting (Table 1 and its figures)."""
