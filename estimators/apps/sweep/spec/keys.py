"""The sweep spec's keys: :data:`KEYS` (every top-level key, its type and meaning: the README's table),
:data:`VARY_AXES` (the axes of ``[vary]``) and the defaults and limits the parser applies."""

from __future__ import annotations

#: top-level keys: (type in words, meaning) -- the README's table
KEYS: dict[str, tuple[str, str]] = {
    "name": ("string", "name of the sweep (default: the file name without .toml)"),
    "description": ("string", "free text, kept in sweep.json"),
    "model": ("string", '"four-wheel" or "kinematic" (required)'),
    "estimators": ("list of strings", "estimator registry names, plugins included (required)"),
    "profiles": ("list of strings", 'built-in profile names, "highway:<scenario>" or .csv/.npz files '
                                    "(relative to the spec file) (required)"),
    "duration": ("number", "seconds per run (default: the model's default profile duration, "
                           "kinematic 100 s, four-wheel 60 s)"),
    "seeds": ("int or list of ints", "n: seeds 0..n-1, or the seeds themselves (default 1); a run's seed "
                                     "seeds its plant noise, its profile (multisine, highway-env) and its "
                                     "estimator's random stream, as in `vehicle-estimation run --seed`"),
    "estimate": ("list of strings", "parameters to estimate (default: the model's, m, Cx, Cy / lf, lr); with an "
                                 "estimator tyre (see estimator_options) also mu (needs tyre = \"magic-formula\") "
                                 "and the offsets b_r, b_ay, b_delta, checked against every estimator's model by its "
                                 "own rule"),
    "sensor": ("string", '"full-state" (default) or "imu" (four-wheel only)'),
    "tyre": ("string", 'the plant\'s tyres: "linear" (default, the estimators\' model) or "magic-formula" '
                       "(Pacejka tyres that saturate; four-wheel only)"),
    "friction": ("number", 'the plant\'s friction coefficient, > 0 (default 1.0, dry asphalt); only with '
                           'tyre = "magic-formula"; not with vary.friction'),
    "input_noise": ("number or list of numbers", "std of the plant's measured action, as `run --input-noise`: "
                                                 "a number (every input channel) or one per input channel "
                                                 "(four-wheel s_FL, s_FR, s_RL, s_RR, delta; kinematic delta, "
                                                 "a), each >= 0 (default 0, exact); the estimators get the "
                                                 "measured action"),
    "input_delay": ("number", "the plant's input delay in seconds (the vehicle moves under the action "
                              "given that long before; the estimators get the action as logged), >= 0, a multiple "
                              "of the step (default 0; four-wheel and kinematic)"),
    "offsets": ("table", "the plant's sensor offsets (four-wheel): b_r (gyro, rad/s), b_ay (lateral "
                         "accelerometer of the imu sensor, m/s^2), b_delta (steering-angle sensor, rad); measured = "
                         "true + offset (default 0; an estimator models them with its full layout, estimator_options)"),
    "known": ("table", "what the estimators are told about model parameters they do not estimate, as `run "
                       "--known`: name = value (told exactly), name = [mean, std] or name = \"mean+-std\" "
                       "(told with an uncertainty: estimated with that prior, its columns follow the "
                       "estimated ones); names not given are told the plant's true value"),
    "init": ("table", "a fixed prior mean per estimated parameter, as `run --init` (default: the "
                      "estimator's default prior, the default vehicle); not with vary.init_scale"),
    "vehicles": ("array of tables", "named vehicles: name = \"...\" and any of m, lf, lr, Cx, Cy, CA, J "
                                    "(J: else derived); missing parameters take the default vehicle"),
    "vehicle_ranges": ("table", "count = n vehicles (named drawn-0000, ...) drawn uniformly from "
                                "name = [low, high] ranges, seed = s (default 0); vehicle i is the same "
                                "whatever count"),
    "vary": ("table", "axes, full factorial with everything above: " + ", ".join(
        ["init_scale", "measurement_noise_scale", "process_noise_scale", "prior_std", "friction"])),
    "estimator_options": ("table of tables", "[estimator_options.<name>] keyword arguments of that "
                                             "estimator (e.g. switch_off = true, nis_window = 200, input_noise = "
                                             "[...]; tyre = \"magic-formula\" or layout = \"full\": the "
                                             "estimator's model with mu and the offsets estimable)"),
    "traces": ("bool", "also write decimated time series to DIR/traces (default false)"),
    "trace_dt": ("number", "seconds between trace samples (default 0.1, at least one step)"),
    "batch_size": ("int", "at most this many runs per batch (default 256); a batch is one task"),
}
#: the axes of [vary]: meaning
VARY_AXES: dict[str, str] = {
    "init_scale": "each estimated parameter's prior mean = scale x its true value",
    "measurement_noise_scale": "the plant's sensor noise x scale (the estimator is told the default noise)",
    "process_noise_scale": "the plant's process noise x scale (the estimator is told the default noise)",
    "prior_std": "relative std of the prior of every estimated parameter (the estimator's theta_std0; "
                 "default 0.3)",
    "friction": 'the plant\'s friction coefficient (needs tyre = "magic-formula"; not with the friction key)',
}
#: axes that change the simulated data (the others change only the estimation)
SIM_AXES = ("measurement_noise_scale", "process_noise_scale", "friction")
DEFAULT_BATCH_SIZE = 256
DEFAULT_TRACE_DT = 0.1
MAX_BATCH_SIZE = 100_000
