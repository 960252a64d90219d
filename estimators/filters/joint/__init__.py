"""The joint filters (joint EKF, joint UKF on the augmented state): reference, options, compiled kernel."""
