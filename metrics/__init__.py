"""Metrics: error signals, windows and statistics over runs."""
