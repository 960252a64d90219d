"""``vehicle-estimation rl-bench``: excitation policies on VehicleExcitation-v0, held-out vehicles and seeds.

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.rl_bench`.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

import gymnasium as gym

from estimators.apps.rl import cma_policy
from estimators.apps.rl.baselines import HELD_OUT_SEED_BASE, ConstantPolicy, ProfilePolicy, RandomPolicy, evaluate
from estimators.apps.rl.cma_policy import OBJECTIVES, POLICIES
from estimators.core.limits import RequestTooLarge, check_time, estimator_bytes, steps_of

from .common import UsageError, check_duration, check_fits, fail, strict_json, writable_file, write_markdown


TARGET_RATIO = 0.7


def _fail(msg) -> int:
    return fail("rl-bench", msg)


#: the task's time step and default horizon (s)
_TASK_DT, _TASK_HORIZON = 0.01, 20.0


def _check_size(args) -> None:
    """Memory: the held-out vector task (``--episodes`` rows, one batched estimator), the training task
    (population x training episodes rows) and the replayed profiles (one sample per step of the horizon);
    time: one CMA-ES generation must fit in ``--budget`` (training starts a generation only while the budget
    lasts, so a generation longer than the budget would run unbounded)."""
    horizon = _TASK_HORIZON if args.horizon is None else args.horizon
    train_h = horizon if args.train_horizon is None else args.train_horizon
    pop = args.popsize or 12                         # cma's default for the policies' 11 / 19 parameters: 11 / 12
    rows = max(args.episodes, pop * args.train_episodes)
    samples = steps_of(horizon, _TASK_DT)
    opt, val = ("--episodes", args.episodes) if args.episodes >= pop * args.train_episodes else \
        ("--popsize/--train-episodes", f"{pop}x{args.train_episodes}")
    check_fits(estimator_bytes("four-wheel", rows, 3) + rows * 8192, opt, val, f"a vector task of {rows} rows")
    check_fits(2 * samples * 8 * 32, "--horizon", f"{horizon:g}", f"the replayed profiles of {samples:.3g} steps")
    try:
        check_time(pop * args.train_episodes * steps_of(train_h, _TASK_DT), f"--train-horizon {train_h:g}: one "
                   f"CMA-ES generation ({pop} x {args.train_episodes} episodes)", args.budget,
                   f"the --budget of {args.budget:g} CPU s")
    except RequestTooLarge as exc:
        raise UsageError(str(exc)) from None


def main(args: argparse.Namespace) -> int:
    if args.quick:
        args.episodes, args.generations = 16, 3
    if args.episodes < 1:
        return _fail(f"--episodes must be >= 1, got {args.episodes}")
    if args.generations < 1:
        return _fail(f"--generations must be >= 1, got {args.generations}")
    if not (math.isfinite(args.budget) and 0 < args.budget <= 120):
        return _fail(f"--budget must be in (0, 120] seconds, got {args.budget}")
    if args.horizon is not None and not (math.isfinite(args.horizon) and args.horizon > 0):
        return _fail(f"--horizon must be a positive number of seconds, got {args.horizon}")
    if args.train_horizon is not None and not (math.isfinite(args.train_horizon) and args.train_horizon > 0):
        return _fail(f"--train-horizon must be a positive number of seconds, got {args.train_horizon}")
    if args.seed < 0:
        return _fail(f"--seed must be >= 0, got {args.seed}")
    if args.popsize is not None and args.popsize < 2:
        return _fail(f"--popsize must be >= 2, got {args.popsize}")
    if args.train_episodes < 1:
        return _fail(f"--train-episodes must be >= 1, got {args.train_episodes}")
    if args.objective not in OBJECTIVES:
        return _fail(f"--objective: unknown objective {args.objective!r}; valid: {', '.join(OBJECTIVES)}")
    if args.policy not in POLICIES:
        return _fail(f"--policy: unknown policy {args.policy!r}; valid: {', '.join(POLICIES)}")
    try:
        check_duration(args.horizon, "--horizon", _TASK_DT, "one step of the task")
        check_duration(args.train_horizon, "--train-horizon", _TASK_DT, "one step of the task")
        _check_size(args)
        if args.markdown:
            writable_file(args.markdown, "--markdown", (".md",))
    except UsageError as exc:
        return _fail(exc)
    res = run(args.episodes, args.generations, args.budget, policy=args.policy, objective=args.objective,
              seed=args.seed, popsize=args.popsize, train_episodes=args.train_episodes, horizon=args.horizon,
              train_horizon=args.train_horizon, progress=lambda m: print(m, file=sys.stderr))
    if args.json:
        print(strict_json(res))
    else:
        print(format_table(res))
    if args.markdown:
        write_markdown(args.markdown, format_table(res), getattr(args, "command_line", None),
                   revision=getattr(args, "revision", None))
    return 0


def run(episodes: int, generations: int, budget: float, *, policy: str = "speed-band",
        objective: str = "identification-time", seed: int = 0, popsize: int | None = None, train_episodes: int = 6,
        horizon: float | None = None, train_horizon: float | None = None, progress=print) -> dict:
    """Train the CMA-ES policy, evaluate every policy on the held-out set; the ``--json`` object."""
    cpu0, wall0 = time.process_time(), time.perf_counter()
    env_id = "VehicleExcitation-v0"
    eval_seed = HELD_OUT_SEED_BASE + 1000 * seed
    task_kw = {} if horizon is None else {"horizon": horizon}
    env = gym.make_vec(env_id, num_envs=episodes, vectorization_mode="vector_entry_point", **task_kw)
    core = env.unwrapped.core
    train_h = core.horizon if train_horizon is None else train_horizon
    progress(f"rl-bench: CMA-ES ({policy}, {objective}) for {generations} generations (at most {budget:g} CPU s) "
             f"on {train_h:g}-s training episodes")
    trained = cma_policy.train_cma(budget, policy=policy, objective=objective, popsize=popsize,
                        episodes_per_candidate=train_episodes, train_horizon=train_h, train_seed=seed,
                        generations=generations, progress=progress, **task_kw)
    cma_name = f"cma-{policy}"
    policies = {
        "constant": ConstantPolicy(),
        "random": RandomPolicy(seed),
        "sine-steer": ProfilePolicy("sine-steer", core),
        "multisine": ProfilePolicy("multisine", core, seed=seed),
        cma_name: trained.policy(core),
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
    cma_t = by[cma_name]["median_identified_at_s"]
    ratio = None if best is None or cma_t is None else cma_t / best
    return {
        "env_id": env_id, "episodes": episodes, "eval_seed": eval_seed, "horizon_s": core.horizon,
        "identified_rel_std": core.identified_rel_std, "max_lateral_acceleration": core.a_lat_max,
        "speed_band": list(core.speed_band),
        "cma": {"policy": policy, "objective": objective, "generations": trained.generations,
                "generations_asked": generations, "budget_cpu_s": budget, "cpu_s": trained.cpu_s,
                "wall_s": trained.wall_s, "popsize": trained.popsize,
                "episodes_per_candidate": train_episodes, "training_episodes": trained.evaluations,
                "train_horizon_s": train_h, "parameters": trained.policy(core).describe(),
                "history": [list(h) for h in trained.history]},
        "records": records,
        "best_profile_median_identified_at_s": best,
        "cma_over_best_profile": ratio,
        "target_ratio": TARGET_RATIO,
        "target_met": ratio is not None and ratio <= TARGET_RATIO,
        "cpu_s": time.process_time() - cpu0,
        "wall_s": time.perf_counter() - wall0,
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
    lines.append(f"CMA-ES ({c['policy']}, objective {c['objective']}): {c['generations']} generations of "
                 f"{c['popsize']} x {c['episodes_per_candidate']} training episodes of {c['train_horizon_s']:g} s "
                 f"in {c['cpu_s']:.0f} CPU s ({c['wall_s']:.0f} s wall)")
    ratio = res["cma_over_best_profile"]
    lines.append(f"cma-{c['policy']} / best built-in profile (median identification time): {f(ratio)} "
                 f"(target <= {res['target_ratio']}): {'met' if res['target_met'] else 'NOT met'}")
    lines.append(f"whole run: {res['cpu_s']:.0f} CPU s, {res['wall_s']:.0f} s wall")
    return "\n".join(lines)
