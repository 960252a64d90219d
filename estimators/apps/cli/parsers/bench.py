"""``vehicle-estimation bench``: speed against the filterpy and Gymnasium baselines, as ratios."""

from __future__ import annotations

from .shared import add_json, add_markdown


def add_parser(sub) -> None:
    p = sub.add_parser(
        "bench", help="measure speed against a filterpy baseline and SyncVectorEnv",
        description=__doc__ + "\n\n(a) one Dual UKF step at B=1 against two interlinked filterpy UKFs; "
        "(b) estimator-steps/s at B=1024 per estimator against that baseline; "
        "(c) the native vector env against gymnasium.vector.SyncVectorEnv; "
        "(d) the joint UKF against dynamax (JAX) online at B=1, batched at B=1024 and over a whole sequence "
        "(needs pip install \".[peers]\"; skipped with a note otherwise); "
        "(e) a sweep of 256 runs batched against the same runs one at a time, its throughput on N = cores workers against 1 (one thread each: "
        "sweep_parallel_efficiency), Ray against "
        "the local pool; (g) the joint UKF's step with Magic-Formula tyres (jukf_mf_step_ratio, target <= 1.5), with mu and "
        "offsets estimated and with the latent input, against the linear-tyre step at B=1 and B=256 (CPU time, "
        "median of interleaved repeats). Also the start: the default run (and each estimator's) in a fresh process with an empty "
        "and a warm kernel cache (cold_start_s, warm_start_s), and with the peers extra dynamax's cold start "
        "(dynamax_cold_start_s, cold_start_ratio).",
    )
    add_json(p, "one JSON object with the raw figures")
    p.add_argument("--batch", type=int, default=1024, help="batch size for (b) (default 1024)")
    p.add_argument("--quick", action="store_true", help="fewer steps (noisier figures)")
    p.add_argument("--no-compile-time", action="store_true",
                   help="skip the cold and warm starts (two fresh processes per estimator, about 2 minutes)")
    p.add_argument("--no-sweep", action="store_true", help="skip (e), the sweep benchmarks (about 3 minutes)")
    add_markdown(p, "the table", "measured")
    p.add_argument("--from-json", default=None, metavar="FILE",
                   help="measure nothing: print (and with --markdown write) the table of FILE, the output of an "
                        "earlier bench --json")
