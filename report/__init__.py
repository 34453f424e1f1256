"""Report: LaTeX tables, figures, metrics files and the reproducibility check."""
