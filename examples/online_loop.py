"""The step-wise online loop: an environment, estimators subscribed to it, estimates as they converge.

    python examples/online_loop.py [--duration 60] [--seed 0]

The vehicle's parameters are hidden inside the environment; the Dual UKF and
the Liu-West PF + UKF see only the applied action and the noisy observation
through the subscription wrapper, and report their current estimate in
``info["estimates"]`` on every step.
"""

import argparse

import gymnasium as gym

import estimators
import vehicle_env  # noqa: F401  (registers the environments)
from estimators.apps.experiments.paper import PAPER_GUESS
from estimators.analysis.wrapper import EstimatorSubscription
from vehicle_env.profiles import make_profile

GUESS = PAPER_GUESS     # the paper's initial guess [1500, 1.8e5, 4e4]; the truth is 1700, 1.5e5, 5e4


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--duration", type=float, default=60.0, help="seconds to drive (default 60)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)

    profile = make_profile("multisine", "four-wheel", seed=args.seed)
    env = gym.make("FourWheelVehicle-v0", initial_state=profile.initial_state,
                   max_episode_steps=int(args.duration / 0.01) + 1)
    env = EstimatorSubscription(
        env,
        {"dukf": estimators.make("dukf"), "pf-ukf": estimators.make("pf-ukf")},
        estimator_reset_kwargs={"dukf": {"theta0": GUESS}, "pf-ukf": {"theta0": GUESS}},
    )
    obs, info = env.reset(seed=args.seed)
    truth = info["params"]                      # printed for comparison only; the estimators never see it
    print(f"true: m {truth['m']:.0f} kg, Cx {truth['Cx']:.0f} N, Cy {truth['Cy']:.0f} N/rad")
    print(f"{'t [s]':>6} | {'estimator':>8} | {'m [kg]':>14} | {'Cx [N]':>18} | {'Cy [N/rad]':>17}")
    t, dt = 0.0, env.unwrapped.dt
    steps = int(round(args.duration / dt))
    for k in range(steps):
        obs, reward, terminated, truncated, info = env.step(profile(t))
        t += dt
        if (k + 1) % int(round(5.0 / dt)) == 0 or k + 1 == steps:
            for name, est in info["estimates"].items():
                p, sd = est.params, est.params_std
                print(f"{t:6.1f} | {name:>8} | {p['m'][0]:7.0f} ± {sd['m'][0]:4.0f} | "
                      f"{p['Cx'][0]:9.0f} ± {sd['Cx'][0]:6.0f} | {p['Cy'][0]:8.0f} ± {sd['Cy'][0]:6.0f}"
                      + ("  DIVERGED" if est.health.diverged[0] else ""))
        if terminated or truncated:
            print(f"episode ended at t = {t:.2f} s: {info.get('termination_reason') or 'time limit'}")
            break
    return info["estimates"]


if __name__ == "__main__":
    main()
