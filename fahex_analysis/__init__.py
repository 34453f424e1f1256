"""fahex-analysis: logs, replay, metrics and a digital twin for a fully actuated hexarotor.

The pipeline stages are importable as ``fahex_analysis.ingest``, ``fahex_analysis.replay``,
``fahex_analysis.metrics`` and ``fahex_analysis.report``.
"""

__version__ = "0.1.0"
