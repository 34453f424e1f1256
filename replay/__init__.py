"""Replay: run GEO and INDI open-loop on a recorded log."""
