"""The Liu-West particle filter + UKF: reference, options, compiled particle loops."""
