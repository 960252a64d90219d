"""Train PPO (Stable-Baselines3) on VehicleExcitation-v0 and compare it with the baselines.

Needs the ``rl`` extra: ``pip install ".[rl]"`` (stable-baselines3, which pulls torch). PPO sees the
task through SB3's ``VecEnv`` interface fed by the *native* vector task (one batched estimator for all
``--num-envs`` rows, :mod:`estimators.rl.sb3`), with generalised state-dependent exploration (gSDE:
smooth exploration noise, which a 100 Hz control task needs). The trained policy (deterministic) and
the baselines of ``vehicle-estimation rl-bench`` are then evaluated on the same held-out episodes::

    python examples/train_ppo_excitation.py --timesteps 200000 --num-envs 16
"""

from __future__ import annotations

import argparse
import sys
import time


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--timesteps", type=int, default=100_000, help="PPO environment steps (default 100000)")
    ap.add_argument("--num-envs", type=int, default=16, help="rows of the native vector task (default 16)")
    ap.add_argument("--horizon", type=float, default=10.0, help="episode length in s, training and evaluation")
    ap.add_argument("--episodes", type=int, default=32, help="held-out evaluation episodes (default 32)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-steps", type=int, default=256, help="PPO rollout length per env (default 256)")
    args = ap.parse_args(argv)

    import gymnasium as gym
    from stable_baselines3 import PPO

    import estimators  # noqa: F401  (registers the tasks)
    from estimators.rl.baselines import HELD_OUT_SEED_BASE, ConstantPolicy, ProfilePolicy, RandomPolicy, evaluate
    from estimators.rl.sb3 import make_sb3_vec_env

    venv = make_sb3_vec_env("VehicleExcitation-v0", num_envs=args.num_envs, horizon=args.horizon)
    venv.seed(args.seed)
    model = PPO("MlpPolicy", venv, n_steps=args.n_steps, batch_size=min(256, args.n_steps * args.num_envs),
                use_sde=True, sde_sample_freq=8, learning_rate=3e-4, gamma=0.995, seed=args.seed, verbose=0)
    start = time.perf_counter()
    model.learn(args.timesteps)
    train_s = time.perf_counter() - start
    print(f"PPO: {args.timesteps} steps in {train_s:.0f} s", file=sys.stderr)
    venv.close()

    def ppo(obs, t):
        return model.predict(obs, deterministic=True)[0]

    env = gym.make_vec("VehicleExcitation-v0", num_envs=args.episodes, vectorization_mode="vector_entry_point",
                       horizon=args.horizon)
    core = env.unwrapped.core
    policies = {"constant": ConstantPolicy(), "random": RandomPolicy(args.seed),
                "sine-steer": ProfilePolicy("sine-steer", core), "multisine": ProfilePolicy("multisine", core),
                "ppo": ppo}
    records = [evaluate(p, args.episodes, HELD_OUT_SEED_BASE + args.seed * 1000, env=env).summary(n) for n, p in policies.items()]
    env.close()
    print("| policy | mean return | median identified at [s] | identified | outside limits |")
    print("|---|---|---|---|---|")
    for r in records:
        t = r["median_identified_at_s"]
        print(f"| {r['policy']} | {r['mean_return']:.2f} | {'never' if t is None else f'{t:.2f}'} | "
              f"{r['identified_fraction']:.0%} | {r['outside_limits_fraction']:.1%} |")
    return {"train_s": train_s, "records": records}


if __name__ == "__main__":
    main()
