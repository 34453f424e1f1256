"""Report: LaTeX tables, figures, metrics files and the reproducibility check.

Entry point: ``fahex_analysis.report.outputs.write_report``. Modules: ``definitions`` (stated
metric definitions), ``tables`` (six tables, jinja2 templates in ``templates/``),
``comparisons`` (GEO vs INDI differences with confidence intervals), ``figures``
(matplotlib, no import-time side effects), ``outputs`` (report folder, atomic), ``expected``
(write/check expected metrics), ``golden`` (regenerate ``tests/golden/*.tex``).
"""
