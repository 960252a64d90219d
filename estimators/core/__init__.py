"""The library's core: the estimator interface and containers, health, argument rules, registry (imports nothing above it)."""
