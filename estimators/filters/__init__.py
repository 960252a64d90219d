"""The built-in filters: each family's numpy reference, its options and its compiled kernel, side by side."""
