"""Fisher information and Cramér-Rao bounds."""
