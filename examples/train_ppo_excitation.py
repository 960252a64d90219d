"""Train PPO (Stable-Baselines3) on VehicleExcitation-v0, with a learning curve against the baselines.

Needs the ``rl`` extra: ``pip install ".[rl]"`` (stable-baselines3, which pulls torch). PPO sees the
task through SB3's ``VecEnv`` interface fed by the *native* vector task (one batched estimator for all
``--num-envs`` rows, :mod:`estimators.apps.rl.sb3`), with generalised state-dependent exploration (gSDE:
smooth exploration noise, which a 100 Hz control task needs).

Every ``--eval-every`` steps (and at the start and the end) the policy being trained is evaluated
(deterministic) on the same ``--episodes`` held-out episodes (seeds ``1_000_000 + 1000 * --seed + i``,
never trained on: the first ones of ``vehicle-estimation rl-bench``): mean return, the fraction of the
episodes in which all three parameters were identified (every relative std below 2 %), the median time
to that, the fraction of the steps outside the safety limits. The baselines of ``rl-bench`` (constant,
random, the ``sine-steer`` and ``multisine`` profiles, and the CMA-ES speed-band excitation trained as
``rl-bench`` does for ``--cma-generations`` generations, without its CPU-time cap) are evaluated once on
the same episodes. With ``--out DIR`` it
writes ``learning_curve.csv``, ``learning_curve.json``, ``learning_curve.md`` (tables) and
``learning_curve.png`` (return, identification time and the fractions against the steps, the
baselines as lines), stamped with the date, the machine, the versions and the command line::

    python examples/train_ppo_excitation.py --timesteps 1000000 --horizon 20 --out ppo-curve

Training times are reported as wall time and as CPU time of the process (all of torch's threads), the
evaluations excluded: on a machine shared with other jobs the wall time is inflated, the CPU time much
less so.
"""

from __future__ import annotations

import argparse
import math
import sys
import time

COLUMNS = ("timesteps", "mean_return", "std_return", "identified_fraction", "median_identified_at_s",
           "outside_limits_fraction", "terminated_fraction", "median_final_abs_rel_error", "final_within_2std",
           "train_wall_s", "train_cpu_s", "eval_cpu_s", "loadavg_1min")


#: CPU-time cap of the CMA-ES baseline: none in effect (``rl-bench`` caps at 100 CPU s, which its 28
#: generations need on an idle machine; on a busy one the cap would end training early, and the baseline
#: would depend on the load)
CMA_NO_CAP_S = 1e9


def _parse(argv):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--timesteps", type=int, default=100_000, help="PPO environment steps (default 100000)")
    ap.add_argument("--num-envs", type=int, default=16, help="rows of the native vector task (default 16)")
    ap.add_argument("--horizon", type=float, default=10.0, help="episode length in s, training and evaluation "
                    "(default 10; the task's own is 20)")
    ap.add_argument("--episodes", type=int, default=32, help="held-out evaluation episodes (default 32)")
    ap.add_argument("--seed", type=int, default=0, help="seeds training and the held-out set (default 0)")
    ap.add_argument("--n-steps", type=int, default=256, help="PPO rollout length per env (default 256)")
    ap.add_argument("--eval-every", type=int, default=50_000,
                    help="environment steps between learning-curve checkpoints (default 50000; the checkpoint "
                         "is the first rollout boundary at or after each multiple); 0: only start and end")
    ap.add_argument("--cma-generations", type=int, default=None,
                    help="CMA-ES generations of the speed-band baseline (default rl-bench's, 28); 0 skips it")
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch's CPU threads (default 1: the networks are small, and on a busy machine two "
                         "threads contend: 12 times the CPU time measured on a loaded 2-core machine)")
    ap.add_argument("--replot", metavar="JSON", default=None,
                    help="no training: redraw the Markdown and the figure of a saved learning_curve.json (into "
                         "--out, default the JSON's folder)")
    ap.add_argument("--out", default=None, help="folder for the learning curve's CSV, JSON, Markdown and PNG "
                                                "(default: print the tables only)")
    args = ap.parse_args(argv)
    for name in ("timesteps", "num_envs", "episodes", "n_steps", "torch_threads"):
        if getattr(args, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    for name in ("seed", "eval_every"):
        if getattr(args, name) < 0:
            ap.error(f"--{name.replace('_', '-')} must be >= 0, got {getattr(args, name)}")
    if not (math.isfinite(args.horizon) and args.horizon > 0):
        ap.error(f"--horizon must be a positive number of seconds, got {args.horizon}")
    if args.cma_generations is not None and args.cma_generations < 0:
        ap.error(f"--cma-generations must be >= 0, got {args.cma_generations}")
    return args


def _stamp(argv) -> dict:
    """When, where and with what the run was made (for the pages that include its tables)."""
    import datetime
    import os
    import platform
    import shlex
    import subprocess
    from importlib import metadata
    from pathlib import Path

    import torch

    cpu = platform.processor() or "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next((ln.split(":", 1)[1].strip() for ln in f if ln.startswith("model name")), cpu)
    except OSError:
        pass
    versions = {}
    for pkg in ("vehicle-estimation", "stable-baselines3", "torch", "gymnasium", "numpy"):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    git = None
    try:
        here = Path(__file__).resolve().parent
        sha = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=here, capture_output=True, text=True,
                             timeout=10)
        if sha.returncode == 0:
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=here,
                                   capture_output=True, text=True, timeout=10).stdout.strip()
            git = sha.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return {"date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "cpu": cpu, "cores": os.cpu_count(), "platform": platform.platform(),
            "python": platform.python_version(), "torch_threads": torch.get_num_threads(), "versions": versions,
            "git": git, "command": "python examples/train_ppo_excitation.py" + "".join(
                " " + shlex.quote(a) for a in (sys.argv[1:] if argv is None else argv)),
            "loadavg_start": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def _t(x) -> str:
    return "never" if x is None else f"{x:.2f}"


def tables(res: dict) -> str:
    """The Markdown of ``learning_curve.md``: the stamp, the curve and the baselines."""
    s, tr, c = res["stamp"], res["training"], res["config"]
    v = s["versions"]
    load = ("" if tr["loadavg_start"] is None else
            f"; 1-min load average {tr['loadavg_start'][0]:.1f} when training started, {tr['loadavg_end'][0]:.1f} "
            "when it ended")
    lines = [
        f"PPO on `VehicleExcitation-v0`, {c['horizon_s']:g}-s episodes, {c['num_envs']} training rows; every "
        f"checkpoint evaluated (deterministic) on the same {c['episodes']} held-out episodes (seeds "
        f"{res['eval_seed']}–{res['eval_seed'] + c['episodes'] - 1}), the baselines once on them.",
        "",
        f"Measured {s['date']} on {s['cpu']} ({s['cores']} cores{load}), Python {s['python']}, torch {v['torch']} "
        f"({s['torch_threads']} threads), stable-baselines3 {v['stable-baselines3']}, gymnasium "
        f"{v['gymnasium']}, numpy {v['numpy']}, vehicle-estimation {v['vehicle-estimation']}"
        f"{'' if s['git'] is None else ' (' + s['git'] + ')'}: `{s['command']}`.",
        "",
        f"Training: {tr['timesteps']} steps in {tr['wall_s']:.0f} s wall, {tr['cpu_s']:.0f} CPU s (the process, "
        f"all threads; the {len(res['curve'])} evaluations excluded: they took {tr['eval_wall_s']:.0f} s wall); "
        f"the whole run {tr['run_wall_s']:.0f} s wall, {tr['run_cpu_s']:.0f} CPU s.",
        "",
        "| steps | mean return | identified | median identified at [s] | steps outside limits | "
        "training wall [s] | training CPU [s] |",
        "|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for r in res["curve"]:
        lines.append(f"| {r['timesteps']} | {r['mean_return']:.2f} | {r['identified_fraction']:.0%} | "
                     f"{_t(r['median_identified_at_s'])} | {r['outside_limits_fraction']:.1%} | "
                     f"{r['train_wall_s']:.0f} | {r['train_cpu_s']:.0f} |")
    lines += ["", "| policy | mean return | identified | median identified at [s] | steps outside limits |",
              "|---|---:|---:|---:|---:|"]
    for r in res["baselines"] + [res["ppo"]]:
        name = f"ppo ({res['ppo']['timesteps']} steps)" if r is res["ppo"] else r["policy"]
        lines.append(f"| {name} | {r['mean_return']:.2f} ± {r['std_return']:.2f} | {r['identified_fraction']:.0%} "
                     f"| {_t(r['median_identified_at_s'])} | {r['outside_limits_fraction']:.1%} |")
    return "\n".join(lines) + "\n"


def plot(res: dict, path) -> None:
    """``learning_curve.png``: return, median identification time and the fractions against the steps."""
    import textwrap

    from matplotlib.figure import Figure
    from matplotlib.ticker import FuncFormatter

    curve, horizon = res["curve"], res["config"]["horizon_s"]
    x = [r["timesteps"] for r in curve]
    fig = Figure(figsize=(8, 9), layout="constrained")
    ax_r, ax_t, ax_f = fig.subplots(3, 1, sharex=True, height_ratios=(3, 3, 2))
    colours = dict(zip(("constant", "random", "sine-steer", "multisine", "cma-speed-band"),
                       ("0.55", "tab:brown", "tab:orange", "tab:green", "tab:purple")))
    ax_r.plot(x, [r["mean_return"] for r in curve], "o-", color="tab:blue", ms=3, label="PPO (deterministic)")
    for b in res["baselines"]:
        col = colours.get(b["policy"], "k")
        ax_r.axhline(b["mean_return"], ls="--", color=col, lw=1.2, label=f"{b['policy']} ({b['mean_return']:.2f})")
        t = b["median_identified_at_s"]
        if t is None:
            ax_t.plot([], [], ls="--", color=col, label=f"{b['policy']}: never")
        else:
            ax_t.axhline(t, ls="--", color=col, lw=1.2, label=f"{b['policy']} ({t:.2f} s)")
    # the return axis spans the baselines and PPO's later checkpoints; a checkpoint far below (an early
    # policy outside the limits) is marked at the bottom edge with its value
    rets = [r["mean_return"] for r in curve]
    ref = [b["mean_return"] for b in res["baselines"]] + rets[:1] + rets[len(rets) // 2:]
    lo, hi = min(ref), max(ref + rets)
    span = max(hi - lo, 1.0)
    bottom = lo - 0.6 * span
    ax_r.set_ylim(bottom, hi + 0.15 * span)
    below = [(xi, v) for xi, v in zip(x, rets) if v < bottom]
    if below:
        ax_r.plot([b[0] for b in below], [bottom] * len(below), "v", color="tab:blue", ms=6, clip_on=False,
                  label="PPO below the axis (value)")
        for xi, v in below:
            ax_r.annotate(f"{v:.1f}", (xi, bottom), xytext=(0, 6), textcoords="offset points", fontsize=7,
                          color="tab:blue", rotation=90, ha="center", va="bottom")
    ax_r.set_ylabel("mean return")
    ax_r.set_title(f"PPO on VehicleExcitation-v0 ({horizon:g}-s episodes): {res['config']['episodes']} "
                   f"held-out episodes per point", fontsize=10)
    ax_r.legend(fontsize=7, loc="lower right")
    ax_r.grid(alpha=0.3)
    t = [r["median_identified_at_s"] for r in curve]
    ax_t.plot(x, [math.nan if v is None else v for v in t], "o-", color="tab:blue", ms=3, label="PPO median")
    never = [xi for xi, v in zip(x, t) if v is None]
    if never:
        ax_t.plot(never, [horizon] * len(never), "x", color="tab:red", label="PPO: never (under half identified)")
    ax_t.set_ylim(0, horizon * 1.05)
    ax_t.set_ylabel("median time to identify\nm, Cx, Cy [s]")
    ax_t.legend(fontsize=7, loc="best")
    ax_t.grid(alpha=0.3)
    ax_f.plot(x, [100 * r["identified_fraction"] for r in curve], "o-", color="tab:blue", ms=3,
              label="episodes identified")
    ax_f.plot(x, [100 * r["outside_limits_fraction"] for r in curve], "s--", color="tab:red", ms=3,
              label="steps outside the limits")
    ax_f.set_ylim(-3, 103)
    ax_f.set_ylabel("PPO [%]")
    ax_f.set_xlabel("PPO environment steps")
    ax_f.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v / 1000:g}k" if v else "0"))
    ax_f.legend(fontsize=7, loc="center right")
    ax_f.grid(alpha=0.3)
    s = res["stamp"]
    stamp = textwrap.fill(f"{s['date']}, {s['cpu']} ({s['cores']} cores), torch {s['versions']['torch']} "
                          f"({s['torch_threads']} threads), SB3 {s['versions']['stable-baselines3']}: {s['command']}",
                          150)
    fig.text(0.01, 0.0, stamp, fontsize=6, va="bottom", color="0.4")
    fig.get_layout_engine().set(rect=(0, 0.03, 1, 0.97))
    fig.savefig(path, dpi=120)


def write(res: dict, out) -> list:
    """Write the artefacts into the folder ``out``; returns their paths."""
    import csv
    import json
    from pathlib import Path

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    paths = [out / f"learning_curve.{e}" for e in ("csv", "json", "md", "png")]
    with open(paths[0], "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=COLUMNS, extrasaction="ignore", lineterminator="\n")
        w.writeheader()
        for r in res["curve"]:
            w.writerow({k: ("" if r[k] is None else r[k]) for k in COLUMNS})
    paths[1].write_text(json.dumps({k: v for k, v in res.items() if k != "model"}, indent=1) + "\n")
    paths[2].write_text(tables(res))
    plot(res, paths[3])
    return paths


def replot(path, out=None) -> dict:
    """Redraw ``learning_curve.md`` and ``.png`` from a saved ``learning_curve.json`` (its stamp unchanged:
    the numbers are the saved run's)."""
    import json
    from pathlib import Path

    res = json.loads(Path(path).read_text())
    out = Path(path).parent if out is None else Path(out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "learning_curve.md").write_text(tables(res))
    plot(res, out / "learning_curve.png")
    print(tables(res), end="")
    return res


def main(argv=None) -> dict:
    args = _parse(argv)
    if args.replot is not None:
        return replot(args.replot, args.out)

    import os

    import gymnasium as gym
    import torch
    from stable_baselines3 import PPO

    import estimators  # noqa: F401  (registers the tasks)
    from estimators.apps.cli.parsers.rl_bench import DEFAULT_GENERATIONS
    from estimators.apps.rl.baselines import HELD_OUT_SEED_BASE, evaluate, reference_policies
    from estimators.apps.rl.cma_policy import train_cma
    from estimators.apps.rl.sb3 import LearningCurve, make_sb3_vec_env

    def progress(msg):
        print(msg, file=sys.stderr, flush=True)

    torch.set_num_threads(args.torch_threads)
    run_wall0, run_cpu0 = time.perf_counter(), time.process_time()
    stamp = _stamp(argv)
    eval_seed = HELD_OUT_SEED_BASE + args.seed * 1000
    task_kw = {"horizon": args.horizon}

    env = gym.make_vec("VehicleExcitation-v0", num_envs=args.episodes, vectorization_mode="vector_entry_point",
                       **task_kw)
    core = env.unwrapped.core
    policies = reference_policies(core, args.seed)
    gens = DEFAULT_GENERATIONS if args.cma_generations is None else args.cma_generations
    cma = None
    if gens > 0:
        progress(f"CMA-ES speed-band baseline ({gens} generations, as rl-bench; no CPU-time cap)")
        trained = train_cma(CMA_NO_CAP_S, generations=gens, train_horizon=args.horizon, train_seed=args.seed,
                            progress=progress, **task_kw)
        policies["cma-speed-band"] = trained.policy(core)
        cma = {"generations": trained.generations, "popsize": trained.popsize, "cpu_s": trained.cpu_s,
               "wall_s": trained.wall_s, "parameters": trained.policy(core).describe()}
    baselines = []
    try:
        for name, pol in policies.items():
            progress(f"evaluating {name} on {args.episodes} held-out episodes")
            baselines.append(evaluate(pol, args.episodes, eval_seed, env=env).summary(name))
    finally:
        env.close()

    venv = make_sb3_vec_env("VehicleExcitation-v0", num_envs=args.num_envs, **task_kw)
    venv.seed(args.seed)
    model = PPO("MlpPolicy", venv, n_steps=args.n_steps, batch_size=min(256, args.n_steps * args.num_envs),
                use_sde=True, sde_sample_freq=8, learning_rate=3e-4, gamma=0.995, seed=args.seed, verbose=0)
    curve = LearningCurve(args.eval_every, args.episodes, eval_seed, progress=progress, **task_kw)
    progress(f"PPO: {args.timesteps} steps, {args.num_envs} rows, evaluated every {args.eval_every} steps")
    load0 = list(os.getloadavg()) if hasattr(os, "getloadavg") else None
    w0, c0 = time.perf_counter(), time.process_time()
    model.learn(args.timesteps, callback=curve)
    wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    venv.close()
    eval_wall = sum(e.wall_s for e in curve.evaluations)
    final = curve.rows[-1]
    train = {"timesteps": int(model.num_timesteps), "wall_s": final["train_wall_s"], "cpu_s": final["train_cpu_s"],
             "eval_wall_s": eval_wall, "learn_wall_s": wall, "learn_cpu_s": cpu, "loadavg_start": load0,
             "loadavg_end": list(os.getloadavg()) if hasattr(os, "getloadavg") else None,
             "run_wall_s": time.perf_counter() - run_wall0, "run_cpu_s": time.process_time() - run_cpu0}
    progress(f"PPO: {train['timesteps']} steps in {train['wall_s']:.0f} s wall, {train['cpu_s']:.0f} CPU s "
             f"(evaluations excluded)")
    res = {"stamp": stamp,
           "config": {"env_id": "VehicleExcitation-v0", "timesteps": args.timesteps, "num_envs": args.num_envs,
                      "horizon_s": args.horizon, "episodes": args.episodes, "seed": args.seed,
                      "n_steps": args.n_steps, "eval_every": args.eval_every, "cma_generations": gens,
                      "torch_threads": args.torch_threads,
                      "ppo": {"policy": "MlpPolicy", "use_sde": True, "sde_sample_freq": 8, "learning_rate": 3e-4,
                              "gamma": 0.995, "batch_size": min(256, args.n_steps * args.num_envs)}},
           "eval_seed": eval_seed, "training": train, "curve": curve.rows, "baselines": baselines, "cma": cma,
           "ppo": dict(final, policy="ppo")}
    res["records"] = baselines + [res["ppo"]]
    if args.out is not None:
        for p in write(res, args.out):
            progress(f"wrote {p}")
    print(tables(res), end="")
    res["model"] = model
    return res


if __name__ == "__main__":
    main()
