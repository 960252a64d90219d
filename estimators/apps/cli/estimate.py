"""``vehicle-estimation estimate``: estimation on a measured log (no simulator, no truth).

Example::

    vehicle-estimation estimate --data drive.csv --model four-wheel --sensor imu --estimator dukf \\
      --init m=1500,Cx=180000,Cy=40000 --known lf=1.3,lr=1.6,CA=0.5+-0.05 --json --out estimates.csv

The log (CSV, Parquet or NPZ) has a time column ``t`` (s) and the model's
columns by name (four-wheel inputs ``s_FL, s_FR, s_RL, s_RR, delta`` and
measurements ``vx, vy, r`` or ``vx, ay, r``; kinematic ``delta, a`` and
``x, y, psi, v``), SI units and radians; an empty or NaN measurement cell is a
missing measurement. ``--json`` prints one object (``model, estimator, steps,
final, final_std, crlb_std, diverged, inconsistent, ...``); the Cramér-Rao
bound is computed along the estimated trajectory at the estimated parameters.
A log that cannot be read exits 2 naming the file, the column and the row.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

from .common import UsageError, fail, names_list, strict_json, writable_file
from .options import OptionError, parse_channels, parse_known


def add_parser(sub) -> None:
    p = sub.add_parser("estimate", help="estimate the parameters from a measured log (--data LOG)",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, metavar="LOG", help="the log: .csv, .parquet or .npz")
    p.add_argument("--model", default="four-wheel", help="four-wheel (default) or kinematic")
    p.add_argument("--sensor", default="full-state", help="four-wheel sensor: full-state (default) or imu")
    p.add_argument("--estimator", default="dukf", help="estimator name (default dukf)")
    p.add_argument("--tyre", default="linear", choices=("linear", "magic-formula"),
                   help="the estimator's tyres: linear (default) or magic-formula (saturating, with the friction "
                        "coefficient mu and the sensor offsets b_r, b_ay, b_delta as parameters; numpy reference)")
    p.add_argument("--compare-tyres", action="store_true",
                   help="run linear and Magic-Formula tyres on the log and report both log-likelihoods and which "
                        "the data prefer (--estimate names both estimate; mu only the Magic-Formula one)")
    p.add_argument("--estimate", default=None, metavar="NAMES",
                   help="comma-separated parameters to estimate (default lf,lr kinematic; m,Cx,Cy four-wheel)")
    p.add_argument("--init", default="", metavar="NAME=VALUE,...", help="initial guess (default: the default car)")
    p.add_argument("--init-std", type=float, default=None, metavar="REL",
                   help="relative prior std of every estimated parameter (default 0.3)")
    p.add_argument("--known", default="", metavar="NAME=VALUE[+-STD],...",
                   help="the parameters not estimated (default: the default car's); NAME=MEAN+-STD gives an "
                        "uncertainty, e.g. CA=0.5+-0.05")
    p.add_argument("--measurement-noise", default=None, metavar="STD[,STD...]",
                   help="sensor noise std (one value or one per measured channel; default the automotive defaults)")
    p.add_argument("--process-noise", default=None, metavar="STD[,STD...]",
                   help="process noise std per state per step (default the environments')")
    p.add_argument("--input-noise", default=None, metavar="STD[,STD...]",
                   help="std of the logged inputs (one value, or one per input channel; default 0: exact): the "
                        "joint filters (jukf, jekf) model the true input as a latent state, its walk measured "
                        "from the log")
    p.add_argument("--latency", default="0", metavar="SECONDS|auto",
                   help="the inputs' delay: the vehicle moved under the input logged SECONDS before (a multiple of "
                        "dt; the first rows get the first input), or auto: the delay of 0-200 ms (steps of dt) with "
                        "the largest marginal log-likelihood, with its 95 %% profile-likelihood interval (default 0)")
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")
    p.add_argument("--out", default=None, metavar="FILE", help="write the time series (.csv, .parquet or .npz)")
    p.add_argument("--plot", default=None, metavar="PNG", help="write a figure of the estimates with +-2 std")
    p.add_argument("--no-crlb", action="store_true", help="skip the Cramér-Rao bound")
    p.set_defaults(func=main)


def _fail(msg) -> int:
    return fail("estimate", msg)


def validate(args) -> dict:
    """Check every argument and the output paths before the log is read; the keywords of the estimation."""
    import estimators
    from estimators.core.base import DEFAULT_ESTIMATE, DEFAULT_THETA_STD0
    from estimators.core.known import KnownError, check_known_names
    from estimators.analysis.logs import FORMATS
    from vehicle_env.models import MODELS, make_model

    from .run import check_init, parse_assignments

    if args.model not in MODELS:
        raise UsageError(f"--model: unknown model {args.model!r}; valid models are {', '.join(MODELS)}")
    if args.estimator not in estimators.available():
        raise UsageError(f"--estimator: unknown estimator {args.estimator!r}; available: "
                         f"{', '.join(estimators.available())}")
    try:
        model = make_model(args.model, sensor=args.sensor)
    except ValueError as exc:
        raise UsageError(f"--sensor: {exc}") from None
    if args.tyre != "linear" or args.compare_tyres:
        if args.model != "four-wheel":
            raise UsageError(f"--tyre/--compare-tyres: the {args.model} model has no tyres (four-wheel only)")
        model = make_model(args.model, sensor=args.sensor, tyre="magic-formula")
    names = names_list(args.estimate, "--estimate", model.param_names, "parameter") or DEFAULT_ESTIMATE[args.model]
    init = parse_assignments(args.init, "--init")
    try:
        known = parse_known(args.known)
        mnoise = parse_channels(args.measurement_noise, "--measurement-noise", model.measurement_names)
        pnoise = parse_channels(args.process_noise, "--process-noise", model.state_names)
        inoise = parse_channels(args.input_noise, "--input-noise", model.input_names)
    except OptionError as exc:
        raise UsageError(str(exc)) from None
    extra = [n for n in init if n not in names]
    if extra:
        raise UsageError(f"--init: {', '.join(extra)} is not estimated (estimated: {', '.join(names)})")
    try:
        check_known_names(known, args.model, model.param_names, names)
    except KnownError as exc:
        raise UsageError(f"--known: {exc}") from None
    if mnoise is not None and (mnoise == 0 or (isinstance(mnoise, list) and min(mnoise) <= 0)):
        raise UsageError("--measurement-noise: every std must be > 0")
    import numpy as np

    from estimators.core.arguments import noise_variance

    for opt, noise, chans, definite in (("--measurement-noise", mnoise, model.measurement_names, True),
                                        ("--process-noise", pnoise, model.state_names, False)):
        if noise is not None:
            try:
                noise_variance(np.broadcast_to(np.asarray(noise, float), (1, len(chans))), chans,
                               opt.lstrip("-").replace("-", "_"), definite)
            except ValueError as exc:
                raise UsageError(f"{opt}: {exc}") from None
    if args.init_std is not None and not (math.isfinite(args.init_std) and args.init_std > 0):
        raise UsageError(f"--init-std must be a positive number, got {args.init_std}")
    check_init(names, init, DEFAULT_THETA_STD0 if args.init_std is None else args.init_std, "--init", "--init-std")
    if args.out is not None:
        writable_file(args.out, "--out", FORMATS)
    if args.plot is not None:
        writable_file(args.plot, "--plot", (".png",))
    if os.path.realpath(args.data) in {os.path.realpath(p) for p in (args.out, args.plot) if p is not None}:
        raise UsageError(f"--out/--plot {args.data!r} would overwrite the log --data")
    latency = args.latency
    if latency != "auto":
        try:
            latency = float(latency)
        except ValueError:
            raise UsageError(f"--latency must be a number of seconds >= 0 or 'auto', got {args.latency!r}") from None
        if not (math.isfinite(latency) and 0 <= latency <= 10):
            raise UsageError(f"--latency must be a number of seconds in [0, 10] or 'auto', got {args.latency!r}")
    kw = {}
    if mnoise is not None:
        kw["measurement_noise"] = mnoise
    if pnoise is not None:
        kw["process_noise"] = pnoise
    if args.tyre != "linear":
        kw["tyre"] = args.tyre
    if inoise is not None and inoise != 0:
        if not getattr(estimators.get(args.estimator), "supports_input_noise", False):
            raise UsageError(f"--input-noise: the {args.estimator} estimator has no latent input yet; use "
                             "--estimator jukf or jekf")
        kw["input_noise"] = inoise
    return {"names": tuple(names), "init": init, "known": known, "kw": kw, "latency": latency}


def main(args: argparse.Namespace) -> int:
    from estimators.analysis.logs import LogError, estimate_log, read_log

    try:
        v = validate(args)
    except UsageError as exc:
        return _fail(exc)
    try:
        data = read_log(args.data, args.model, args.sensor)
    except LogError as exc:
        return _fail(exc)
    names = v["names"]
    print(f"estimating {', '.join(names)} with {args.estimator} on {data.t.shape[0]} rows of {args.data} "
          f"(dt {data.dt:g} s)", file=sys.stderr)
    if v["latency"] != "auto":
        from estimators.analysis.latency import latency_steps

        try:
            latency_steps(v["latency"], data.dt)
        except ValueError as exc:
            return _fail(f"--latency: {exc}")
    if "input_noise" in v["kw"]:          # the latent input's walk, measured from the logged inputs
        from estimators.filters.joint.latent import input_walk_from

        walk = input_walk_from(data.u, v["kw"]["input_noise"], window=max(2, round(10.0 / data.dt)))
        v["kw"]["input_walk"] = walk.reshape(-1, walk.shape[-1]).max(axis=0)     # one walk per channel
    if args.compare_tyres:
        return _compare(args, v, data)
    res = estimate_log(data, estimator=args.estimator, init=v["init"] or None, known=v["known"] or None,
                       estimate=names, theta_std0=args.init_std, crlb=not args.no_crlb, latency=v["latency"],
                       **v["kw"])
    out = res.summary()
    if res.backend == "numpy" and res.tyre != "linear":
        print("backend: numpy reference (the compiled kernels know the classic parameter layout only)",
              file=sys.stderr)
    if args.out:
        res.write(args.out)
    if args.plot:
        _plot(res, args.plot)
    if args.json:
        print(strict_json(out))
    else:
        print(_format(out))
    return 0


def _compare(args, v: dict, data) -> int:
    """``--compare-tyres``: both tyre laws on the log; the JSON object holds each run's summary."""
    from estimators.analysis.logs import compare_tyres

    kw = {k: x for k, x in v["kw"].items() if k != "tyre"}
    res = compare_tyres(data, estimate=v["names"], init=v["init"] or None, estimator=args.estimator,
                        known=v["known"] or None, theta_std0=args.init_std, crlb=False, latency=v["latency"], **kw)
    out = {"compare_tyres": {"log_likelihood": res["log_likelihood"], "preferred": res["preferred"],
                             "gain": res["gain"]},
           "linear": res["linear"].summary(), "magic-formula": res["magic-formula"].summary()}
    if args.json:
        print(strict_json(out))
        return 0
    for tyre in ("linear", "magic-formula"):
        print(f"## {tyre} tyres\n\n{_format(out[tyre])}\n")
    ll = res["log_likelihood"]
    print(f"log-likelihood: linear {ll['linear']:.6g}, magic-formula {ll['magic-formula']:.6g}; the data prefer "
          f"{res['preferred']} tyres (gain of the Magic-Formula model {res['gain']:+.3g}; it has mu as one "
          "parameter more)")
    return 0


def _format(out: dict) -> str:
    flags = " [DIVERGED: " + "; ".join(out["divergence_reasons"]) + "]" if out["diverged"] else ""
    lines = [f"{out['estimator']} on {out['log']} ({out['model']}, {out['sensor']}): {out['steps']} steps of "
             f"{out['dt']:g} s{flags}", "", "| parameter | estimate ± std | Cramér-Rao bound (std) |", "|---|---|---|"]
    for n, v in out["final"].items():
        c = (out.get("crlb_std") or {}).get(n)
        lines.append(f"| {n} | {v:.6g} ± {out['final_std'][n]:.3g} | {'-' if c is None else f'{c:.3g}'} |")
    lines.append("")
    lines.append(f"NIS mean (last window) {out['nis_mean']}, inconsistent now: {out['inconsistent']}, "
                 f"inconsistent {100 * out['inconsistent_fraction']:.1f} % of the steps; missing channels "
                 f"{out['missing']}, rejected {out['rejected']}")
    if "latency_interval_s" in out:
        lo, hi = out["latency_interval_s"]
        lines.append(f"input latency (auto, largest log-likelihood over 0-200 ms): {1000 * out['latency_s']:.0f} ms, "
                     f"95 % profile interval [{1000 * lo:.0f}, {1000 * hi:.0f}] ms"
                     + ("" if out["latency_comparable"] else " (the delays' filters rejected different measurements: "
                        "their likelihoods are not comparable)"))
    elif out.get("latency_s"):
        lines.append(f"input latency (given): {1000 * out['latency_s']:.0f} ms")
    white = out.get("whiteness")
    ll = out.get("log_likelihood")
    lines.append(f"log-likelihood {'-' if ll is None else f'{ll:.6g}'}; whiteness (Ljung-Box, last window) "
                 f"{'-' if white is None else f'{white:.3g}'} of at most {out['whiteness_high']:.3g}, correlated now: "
                 f"{out['correlated']}")
    return "\n".join(lines)


def _plot(res, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    k = len(res.param_names)
    fig, axes = plt.subplots(k, 1, figsize=(7, 2.2 * k), sharex=True, squeeze=False)
    for i, n in enumerate(res.param_names):
        ax = axes[i, 0]
        m, s = res.theta[:, i], res.theta_std[:, i]
        ax.plot(res.t, m, lw=1.2, label=n)
        ax.fill_between(res.t, m - 2 * s, m + 2 * s, alpha=0.25, label="±2 std")
        ax.set_ylabel(n)
        ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("t [s]")
    fig.suptitle(f"{res.estimator} on {os.path.basename(res.log.path)}")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
