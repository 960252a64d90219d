"""Analysis on top of the filters: Fisher information and Cramér-Rao bounds, metrics, logs, the cascade, the subscription wrappers, estimation runs."""
