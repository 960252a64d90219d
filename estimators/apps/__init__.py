"""Applications built on the library: the command line, experiments, sweeps, RL tasks, benchmarks (nothing below imports them)."""
