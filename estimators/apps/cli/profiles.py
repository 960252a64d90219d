"""``vehicle-estimation profiles``: list the input profiles, record highway-env ones.

What the command does; its arguments, defaults and ``--help`` text are in
:mod:`estimators.apps.cli.parsers.profiles`.
"""

from __future__ import annotations

import math
import sys
import warnings

from estimators.core.limits import steps_of
from vehicle_env.models import DEFAULT_DT
from vehicle_env.profiles import SCENARIOS, convert, list_profiles, save_profile
import vehicle_env.profiles as profiles
from vehicle_env.profiles.highway import DEFAULT_DURATION, DEFAULT_FREQUENCY

from .common import UsageError, check_duration, check_fits, fail, writable_file
from .parsers.profiles import MODELS


def _fail(msg: str) -> int:
    return fail("profiles", msg)


def list_main(args) -> int:
    items = list_profiles()
    width = max(len(k) for k in items)
    for name, desc in items.items():
        print(f"{name:<{width}}  {desc}")
    return 0


#: bytes per recorded sample of a highway-env scenario (the ego's signals, the converted inputs, the file rows)
_SAMPLE_BYTES = 1024


def _check_size(args, freq: int) -> None:
    duration = DEFAULT_DURATION if args.duration is None else args.duration
    samples = duration * freq
    check_fits(samples * _SAMPLE_BYTES, "--duration" if args.duration is not None else "--frequency",
               f"{duration:g}" if args.duration is not None else freq, f"a recording of {samples:.3g} samples")
    if args.model != "raw":
        conv = steps_of(duration, args.dt or DEFAULT_DT[args.model])
        check_fits(conv * _SAMPLE_BYTES, "--dt" if args.dt is not None else "--duration",
                   f"{args.dt:g}" if args.dt is not None else f"{duration:g}", f"a profile of {conv:.3g} samples",
                   "choose a larger --dt" if args.dt is not None else None)


def record_main(args) -> int:
    scenario = args.scenario[len("highway:"):] if args.scenario.startswith("highway:") else args.scenario
    if scenario not in SCENARIOS:
        return _fail(f"unknown scenario {args.scenario!r}; valid scenarios are {', '.join(SCENARIOS)}")
    if args.model not in MODELS:
        return _fail(f"unknown --model {args.model!r}; valid models are {', '.join(MODELS)}")
    if args.seed < 0:
        return _fail(f"--seed must be a non-negative integer, got {args.seed}")
    freq = DEFAULT_FREQUENCY if args.frequency is None else args.frequency
    if freq < 1:
        return _fail(f"--frequency must be a positive integer, got {freq!r}")
    if args.dt is not None and not (math.isfinite(args.dt) and args.dt > 0):
        return _fail(f"--dt must be a positive number of seconds, got {args.dt!r}")
    try:
        check_duration(args.duration, "--duration", 1.0 / freq, f"one sample at --frequency {freq}")
    except UsageError as exc:
        return _fail(str(exc))
    try:
        out = writable_file(args.out, "--out", (".csv", ".npz"))
        _check_size(args, freq)
    except UsageError as exc:
        return _fail(str(exc))
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UserWarning)
            prof = profiles.record_scenario(scenario, seed=args.seed, duration=args.duration, frequency=freq,
                                   cache=not args.no_cache)
            if args.model != "raw":
                prof = convert(prof, args.model, dt=args.dt)
    except ValueError as exc:
        return _fail(str(exc).splitlines()[0])
    save_profile(prof, out)
    for w in caught:
        if issubclass(w.category, UserWarning):
            print(f"warning: {w.message}", file=sys.stderr)
    reason = prof.metadata.get("truncated_reason")
    print(f"wrote {out} ({prof.model} inputs, {prof.n_samples} samples, {prof.duration:g} s at dt {prof.dt:g} s"
          + (f"; truncated: {reason}" if reason else "") + ")")
    return 0
