"""estimators: batched dual/joint Kalman and particle filters for vehicle state and parameter estimation."""
