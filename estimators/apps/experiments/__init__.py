"""Experiments built on the estimators: single runs, the paper reproduction, benchmarks."""
