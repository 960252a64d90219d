"""``vehicle-estimation estimate``: estimation on a measured log (no simulator, no truth).

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.estimate`. matplotlib is imported in :func:`_plot` only: it is heavy and
only ``--plot`` needs it.
"""

from __future__ import annotations

import argparse
import math
import os
import sys

import numpy as np

import estimators
from estimators.analysis import logs
from estimators.analysis.latency import latency_steps
from estimators.core.arguments import noise_variance
from estimators.core.base import DEFAULT_ESTIMATE, DEFAULT_THETA_STD0
from estimators.core.known import KnownError, check_known_names
from estimators.filters.latent import input_walk_from
from vehicle_env.models import MODELS, make_model

from .common import UsageError, fail, names_list, strict_json, writable_file
from .options import OptionError, parse_channels, parse_known
from .run import check_init, parse_assignments
from .tier import check_backend, choose_backend


def _fail(msg) -> int:
    return fail("estimate", msg)


def validate(args) -> dict:
    """Check every argument and the output paths before the log is read; the keywords of the estimation."""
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
    check_backend(args.estimator, args.backend)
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
        writable_file(args.out, "--out", logs.FORMATS)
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
                             "--estimator dukf, dekf, jukf or jekf")
        kw["input_noise"] = inoise
    return {"names": tuple(names), "init": init, "known": known, "kw": kw, "latency": latency}


def main(args: argparse.Namespace) -> int:
    try:
        v = validate(args)
    except UsageError as exc:
        return _fail(exc)
    try:
        data = logs.read_log(args.data, args.model, args.sensor)
    except logs.LogError as exc:
        return _fail(exc)
    names = v["names"]
    print(f"estimating {', '.join(names)} with {args.estimator} on {data.t.shape[0]} rows of {args.data} "
          f"(dt {data.dt:g} s)", file=sys.stderr)
    if v["latency"] != "auto":
        try:
            latency_steps(v["latency"], data.dt)
        except ValueError as exc:
            return _fail(f"--latency: {exc}")
    if "input_noise" in v["kw"]:          # the latent input's walk, measured from the logged inputs
        walk = input_walk_from(data.u, v["kw"]["input_noise"], window=max(2, round(10.0 / data.dt)))
        v["kw"]["input_walk"] = walk.reshape(-1, walk.shape[-1]).max(axis=0)     # one walk per channel
    # the tier (--backend auto: the numpy reference while the kernels compile in the background)
    tier = choose_backend(args.estimator, args.backend, compiled=args.tyre == "linear" and not args.compare_tyres)
    if tier.note and not tier.said:
        print(f"vehicle-estimation estimate: {tier.note}", file=sys.stderr)
    if tier.backend is not None:
        v["kw"]["backend"] = tier.backend
    if args.compare_tyres:
        return _compare(args, v, data)
    res = logs.estimate_log(data, estimator=args.estimator, init=v["init"] or None, known=v["known"] or None,
                            estimate=names, theta_std0=args.init_std, crlb=not args.no_crlb,
                            latency=v["latency"], **v["kw"])
    out = res.summary()
    out["backend_note"] = tier.note
    if res.backend == "numpy" and res.tyre != "linear":
        print("backend: numpy reference (this filter's compiled kernels know the classic parameter layout only)",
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
    kw = {k: x for k, x in v["kw"].items() if k != "tyre"}
    res = logs.compare_tyres(data, estimate=v["names"], init=v["init"] or None, estimator=args.estimator,
                             known=v["known"] or None, theta_std0=args.init_std, crlb=False, latency=v["latency"],
                             **kw)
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
