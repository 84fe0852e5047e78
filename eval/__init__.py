"""Evaluation: synthetic ground-truth scans, metrics and benchmarks.

Metrics land in issue 4 and synthetic scans in issue 3.
"""
