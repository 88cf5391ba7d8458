"""Benchmarks: figures printed side by side in one run; never gates, never timed tests."""
