"""Everything read off the paper, in one place: its initial guesses, its filter settings, its published
tables, and how this project reads what the paper leaves ambiguous.

*Dual state and parameter estimation of a four wheel vehicle* (Singh, Dutta, Alam; KTH EL2320), section III.
The paper writes ``R`` for the process noise and ``Q`` for the measurement noise (Thrun's notation, the opposite
of filterpy); below every setting is named in words. Import from here, never retype a number::

    from estimators.apps.experiments.paper import GUESS, PAPER_GUESS, TABLE_III, filter_settings
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

#: the paper's initial parameter guess of the four-wheel experiment (section III.C: "[1500; 18e4; 4e4]")
PAPER_GUESS: dict[str, float] = {"m": 1500.0, "Cx": 1.8e5, "Cy": 4e4}
#: initial guesses per model. The paper gives none for the kinematic experiment; this project starts
#: ``lf, lr`` 30 % off (1.05 and 1.95 m for a true 1.5 m each).
GUESS: dict[str, dict[str, float]] = {"kinematic": {"lf": 1.05, "lr": 1.95}, "four-wheel": dict(PAPER_GUESS)}


class FilterSettings(NamedTuple):
    """One experiment's filter settings as printed in the paper, every entry a standard deviation.

    The paper prints ``R_s``, ``R_p`` and ``Q`` as squares (``diag([0.5^2, ...])``): their diagonals are
    variances, and the values here are their square roots. ``Sigma_s`` and ``Sigma_p`` are printed without
    squares and are read as standard deviations (see :data:`READING`).
    """

    state_std0: tuple          #: Sigma_s: initial state std
    param_std0: tuple          #: Sigma_p: initial parameter std (physical units)
    process_noise: tuple       #: R_s: state process noise std per step
    param_noise: tuple         #: R_p: parameter random-walk std per step (physical units)
    measurement_noise: tuple   #: Q: measurement noise std the filters assume


#: section III.A (kinematic: x, y, psi, v; lf, lr) and III.B/C (four-wheel: vx, vy, r; m, Cx, Cy)
SETTINGS: dict[str, FilterSettings] = {
    "kinematic": FilterSettings(state_std0=(1.0, 1.0, 0.2, 2.0), param_std0=(5.0, 5.0),
                                process_noise=(0.5, 0.5, 0.2, 1.0), param_noise=(1.25, 1.25),
                                measurement_noise=(1.0, 1.0, 1.5, 0.1)),
    "four-wheel": FilterSettings(state_std0=(1.0, 1.0, 0.2), param_std0=(200.0, 2e4, 1.5e4),
                                 process_noise=(1.2, 1.2, 0.45), param_noise=(5.0, 575.0, 275.0),
                                 measurement_noise=(0.2, 0.2, 0.5)),
}
#: experiment A: "simulation noise = 0.1" (read as the std of every measured channel) and 1000 iterations
SIMULATION_NOISE_A = 0.1
ITERATIONS_A = 1000

#: the paper's published results, by the algorithm family its tables name
TABLE_I: dict[str, tuple[float, float]] = {          # lf, lr [m]; actual 1.5, 1.5
    "Dual EKF": (1.5914, 1.5868), "Dual UKF": (1.4407, 1.5463), "PF+UKF": (1.7785, 1.2431)}
TABLE_II: dict[str, tuple[float, float, float]] = {  # "mean error" of vx, vy, r
    "Dual UKF": (0.0117, 0.0546, 0.0138), "PF+UKF": (0.0316, 0.1091, 0.0412)}
TABLE_III: dict[str, tuple[float, float, float]] = {  # m [kg], Cx [N], Cy [N/rad]; actual 1700, 150000, 50000
    "Dual UKF": (1750.0, 150290.0, 48630.0), "PF+UKF": (1700.0, 137400.0, 39850.0)}
#: what the paper says where it gives no number
TABLE_NOTES: dict[tuple[str, str], str] = {
    ("III", "Dual EKF"): "does not converge (section III.B, no numbers)"}

#: the algorithm family (the paper's name) of each built-in estimator, and whose algorithm it is
FAMILY: dict[str, tuple[str, str]] = {
    "dekf-paper": ("Dual EKF", "paper"), "dekf": ("Dual EKF", "project"),
    "dukf-paper": ("Dual UKF", "paper"), "dukf": ("Dual UKF", "project"),
    "pf-ukf": ("PF+UKF", "project"), "jekf": ("joint EKF", "project"), "jukf": ("joint UKF", "project"),
}
#: what each built-in implements, in words (the reports' "implementation" column)
IMPLEMENTATION: dict[str, str] = {
    "dekf-paper": "Algorithm 1, typos corrected only",
    "dekf": "two-stage (cross-covariance) dual EKF: the joint EKF factorised",
    "dukf-paper": "Algorithm 2, typos corrected only",
    "dukf": "two-stage (cross-covariance) dual UKF",
    "pf-ukf": "Algorithm 3, corrected (Liu-West PF + UKF)",
    "jekf": "joint EKF on [x, log theta] (not in the paper)",
    "jukf": "joint UKF on [x, log theta] (not in the paper)",
}


def family(estimator: str) -> tuple[str, str]:
    """``(the paper's algorithm name, "paper" | "project" | "plugin")`` of an estimator name."""
    return FAMILY.get(estimator, (estimator, "plugin"))


def filter_settings(model: str, guess: dict[str, float] | None = None) -> tuple[dict, dict]:
    """``(estimator kwargs, reset kwargs)`` of the paper's filter settings for ``model`` (see :data:`READING`).

    The parameter settings are converted to this project's log-parameter space relative to the initial
    guess: a std ``s`` around ``theta0`` becomes the relative std ``s / theta0``.
    """
    s = SETTINGS[model]
    g = GUESS[model] if guess is None else guess
    theta0 = np.array(list(g.values()), float)
    est = {"process_noise": list(s.process_noise), "measurement_noise": list(s.measurement_noise),
           "param_noise": list(np.asarray(s.param_noise) / theta0)}
    reset = {"x_std0": list(s.state_std0), "theta_std0": list(np.asarray(s.param_std0) / theta0)}
    return est, reset


READING = """\
How this project reads the paper's settings (the paper is partly ambiguous):
- R is the paper's *process* noise and Q its *measurement* noise (Thrun's notation, the opposite of filterpy).
- R_s, R_p and Q are printed as squares, so their diagonals are variances (per step); Sigma_s and Sigma_p are
  printed without squares and read as standard deviations: Sigma_p = diag([200, 2e4, 1.5e4]) then matches the
  initial-guess offsets (200 kg, 3e4 N, 1e4 N/rad); read as variances it would be a 14 kg prior on a 200 kg error.
- Parameter noise is converted to the log-parameter space relative to the initial guess: std(log theta) = std / theta0.
- dt is not given: 0.1 s for the kinematic model (1000 iterations = 100 s) and 0.01 s for the four-wheel model.
- "simulation noise = 0.1" (experiment A) is the std of every measured channel of the simulated data. B/C state
  no simulation noise: they use this project's automotive-grade sensor noise, and Table II adds data simulated
  with the noise the paper's filter assumes (its Q = diag([0.2^2, 0.2^2, 0.5^2])), the only level its numbers
  can be compared with.
- The paper's input signals are not given (B/C used MATLAB's vehicledata, which is not redistributable).
- The paper initialises PF+UKF "from zero", impossible for positive parameters: it starts from the same guess.
- gamma (parameter-noise decay) is not given: each estimator's default is used.
- The kinematic initial guess is not given: lf, lr start 30 % off (1.05 and 1.95 m)."""
