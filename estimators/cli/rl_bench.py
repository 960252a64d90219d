"""``vehicle-estimation rl-bench``: excitation policies on VehicleExcitation-v0, held-out vehicles and seeds.

Evaluates, on the same ``--episodes`` held-out episodes (vehicles drawn from the task's passenger-car
ranges, seeds ``1_000_000 + 1000 * --seed + i``, never used for training): a constant input, uniform
random actions, the built-in ``sine-steer`` and ``multisine`` profiles replayed open loop, and a
multisine excitation optimised with CMA-ES (``cma``) for ``--budget`` seconds on training episodes
(seeds from ``--seed``, ``--train-horizon`` s each). Reports per policy the mean return, the median time
at which every parameter's relative std fell below the task's threshold (2 %; an episode that never gets
there counts as never, so the median is "never" when fewer than half do), the identified fraction, the
final errors and how often they were within 2 std, and the time spent outside the safety limits; then
the CMA-ES policy's median identification time over the best built-in profile's (target <= 0.7).
"""

from __future__ import annotations

import argparse
import json
import sys

TARGET_RATIO = 0.7
EVAL_SEED_BASE = 1_000_000


def add_parser(sub) -> None:
    p = sub.add_parser("rl-bench", help="baselines and a CMA-ES excitation on VehicleExcitation-v0",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--json", action="store_true", help="print one JSON object (a record per policy)")
    p.add_argument("--episodes", type=int, default=64, help="held-out evaluation episodes per policy (default 64)")
    p.add_argument("--budget", type=float, default=100.0,
                   help="CMA-ES training wall time in seconds (default 100; at most 120 on 2 cores)")
    p.add_argument("--horizon", type=float, default=None,
                   help="evaluation episode length in s (default the task's, 20)")
    p.add_argument("--train-horizon", type=float, default=8.0, help="training episode length in s (default 8)")
    p.add_argument("--objective", default="return", help="CMA-ES objective: return (default) or identification-time")
    p.add_argument("--seed", type=int, default=0, help="seeds training and the held-out evaluation set (default 0)")
    p.add_argument("--max-generations", type=int, default=None,
                   help="also stop CMA-ES after this many generations (smoke runs)")
    p.add_argument("--quick", action="store_true", help="16 episodes, 15 s of training (a smoke run)")
    p.set_defaults(func=main)


def _fail(msg: str) -> int:
    print(f"vehicle-estimation rl-bench: {msg}", file=sys.stderr)
    return 2


def main(args: argparse.Namespace) -> int:
    import math

    if args.quick:
        args.episodes, args.budget = 16, 15.0
    if args.episodes < 1:
        return _fail(f"--episodes must be >= 1, got {args.episodes}")
    if not (math.isfinite(args.budget) and 0 < args.budget <= 120):
        return _fail(f"--budget must be in (0, 120] seconds, got {args.budget}")
    if args.horizon is not None and not (math.isfinite(args.horizon) and args.horizon > 0):
        return _fail(f"--horizon must be a positive number of seconds, got {args.horizon}")
    if not (math.isfinite(args.train_horizon) and args.train_horizon > 0):
        return _fail(f"--train-horizon must be a positive number of seconds, got {args.train_horizon}")
    if args.seed < 0:
        return _fail(f"--seed must be >= 0, got {args.seed}")
    if args.max_generations is not None and args.max_generations < 1:
        return _fail(f"--max-generations must be >= 1, got {args.max_generations}")
    from estimators.rl.cma_policy import OBJECTIVES

    if args.objective not in OBJECTIVES:
        return _fail(f"--objective: unknown objective {args.objective!r}; valid: {', '.join(OBJECTIVES)}")
    res = run(args.episodes, args.budget, args.train_horizon, args.objective, args.seed,
              progress=lambda m: print(m, file=sys.stderr), max_generations=args.max_generations,
              horizon=args.horizon)
    if args.json:
        print(json.dumps(res))
    else:
        print(format_table(res))
    return 0


def run(episodes: int, budget: float, train_horizon: float, objective: str, seed: int, progress=print,
        max_generations: int | None = None, horizon: float | None = None) -> dict:
    """Train the CMA-ES policy, evaluate every policy on the held-out set; the ``--json`` object."""
    import gymnasium as gym

    import estimators  # noqa: F401  (registers the tasks)
    from estimators.rl.baselines import ConstantPolicy, ProfilePolicy, RandomPolicy, evaluate
    from estimators.rl.cma_policy import train_cma

    env_id = "VehicleExcitation-v0"
    eval_seed = EVAL_SEED_BASE + 1000 * seed
    env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point",
                       **({} if horizon is None else {"horizon": horizon}))
    core = env.unwrapped.core
    progress(f"rl-bench: CMA-ES for {budget:.0f} s on {train_horizon:g}-s training episodes ({objective})")
    trained = train_cma(budget, train_horizon=train_horizon, train_seed=seed, objective=objective,
                        progress=progress, max_generations=max_generations)
    policies = {
        "constant": ConstantPolicy(),
        "random": RandomPolicy(seed),
        "sine-steer": ProfilePolicy("sine-steer", core),
        "multisine": ProfilePolicy("multisine", core, seed=seed),
        "cma-multisine": trained.policy(),
    }
    records = []
    try:
        for name, pol in policies.items():
            progress(f"rl-bench: evaluating {name} on {episodes} held-out episodes")
            records.append(evaluate(pol, episodes, eval_seed, env=env).summary(name))
    finally:
        env.close()
    by = {r["policy"]: r for r in records}
    profiles = [by[n]["median_identified_at_s"] for n in ("sine-steer", "multisine")
                if by[n]["median_identified_at_s"] is not None]
    best = min(profiles) if profiles else None
    cma_t = by["cma-multisine"]["median_identified_at_s"]
    ratio = None if best is None or cma_t is None else cma_t / best
    return {
        "env_id": env_id, "episodes": episodes, "eval_seed": eval_seed, "horizon_s": core.horizon,
        "identified_rel_std": core.identified_rel_std, "max_lateral_acceleration": core.a_lat_max,
        "speed_band": list(core.speed_band),
        "cma": {"budget_s": budget, "wall_s": trained.wall_s, "generations": trained.generations,
                "training_episodes": trained.evaluations, "train_horizon_s": train_horizon, "objective": objective,
                "policy": trained.policy().describe()},
        "records": records,
        "best_profile_median_identified_at_s": best,
        "cma_over_best_profile": ratio,
        "target_ratio": TARGET_RATIO,
        "target_met": ratio is not None and ratio <= TARGET_RATIO,
    }


def format_table(res: dict) -> str:
    def f(x, fmt="{:.2f}"):
        return "never" if x is None else fmt.format(x)

    lines = [f"{res['env_id']}: {res['episodes']} held-out episodes, horizon {res['horizon_s']:g} s, identified = "
             f"every relative std < {res['identified_rel_std']:.0%}",
             "", "| policy | mean return | median identified at [s] | identified | median final max |error| | "
             "within 2 std | steps outside limits |", "|---|---|---|---|---|---|---|"]
    for r in res["records"]:
        lines.append(f"| {r['policy']} | {r['mean_return']:.2f} ± {r['std_return']:.2f} | "
                     f"{f(r['median_identified_at_s'])} | {r['identified_fraction']:.0%} | "
                     f"{r['median_final_abs_rel_error']:.2%} | {r['final_within_2std']:.0%} | "
                     f"{r['outside_limits_fraction']:.1%} |")
    c = res["cma"]
    lines.append("")
    lines.append(f"CMA-ES: {c['generations']} generations, {c['training_episodes']} training episodes of "
                 f"{c['train_horizon_s']:g} s in {c['wall_s']:.0f} s (objective: {c['objective']})")
    ratio = res["cma_over_best_profile"]
    lines.append(f"cma-multisine / best built-in profile (median identification time): {f(ratio)} "
                 f"(target <= {res['target_ratio']}): {'met' if res['target_met'] else 'NOT met'}")
    return "\n".join(lines)
