"""Benchmarks: python -m benchmarks.NAME, one JSON object per line on stdout."""
