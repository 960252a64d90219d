"""The dual filters (dual UKF, dual EKF and the paper's variants): reference, options, compiled kernel."""
