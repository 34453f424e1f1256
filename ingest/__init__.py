"""Ingest: flight logs to tidy tables."""
