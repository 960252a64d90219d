"""Magic-Formula tyres, the friction coefficient and sensor offsets inside the estimators, on a plant that has them.

The plant is the environment (``tyre="magic-formula"``, offsets as env parameters, vehicles and friction drawn
by its ``param_ranges``); the estimators are told neither the vehicle nor the friction nor the offsets. The
check is the uncertainty promise itself: the truth within 2 reported std. Tolerance: 6 runs x 6 parameters =
36 intervals per filter; a calibrated filter covers each with probability 0.954, so at least 30 covered fails
with probability 0.6 % (binomial; the parameters of one run are correlated, which widens that a little). The
negative control is today's linear-tyre filter on the same logs: its ``Cx`` lies beyond 2 std in most runs.
"""

import json
from functools import lru_cache

import numpy as np
import pytest

from estimators.analysis import runs
from estimators.kernels import default_backend
from vehicle_env.simulation import simulate

from _helpers import INPUT_NOISE as NOISE, noisy_input_check

NAMES = ("m", "Cx", "Cy", "mu", "b_r", "b_ay")
RANGES = {"mu": (0.5, 0.9), "m": (1300.0, 2000.0), "Cx": (1.2e5, 1.8e5), "Cy": (4e4, 7e4)}
B = 6


@pytest.fixture
def out_json(capsys):
    def read():
        return json.loads(capsys.readouterr().out)
    return read


@lru_cache(maxsize=1)
def _plant():
    return simulate("four-wheel", "double-lane-change", {"b_r": 0.005, "b_ay": -0.05}, seeds=B, seed=11,
                    sensor="imu", duration=20.0, tyre="magic-formula", param_ranges=RANGES)


def _z(estimator, tyre, names):
    sim = _plant()
    truth = sim.all_params
    rng = np.random.default_rng(5)
    init = {n: np.zeros(B) if n in ("b_r", "b_ay") else
            np.broadcast_to(truth[n], (B,)) * np.exp(np.sqrt(np.log1p(0.09)) * rng.standard_normal(B)) for n in names}
    tr = runs.estimate(sim, estimator, init=init, estimate_names=names, tyre=tyre, layout="full")
    tv = np.stack([np.broadcast_to(truth[n], (B,)) for n in names], axis=1)
    return (tr.theta[-1] - tv) / tr.theta_std[-1], tr


@pytest.mark.parametrize("estimator", ["dukf", "jukf"])
def test_magic_formula_estimator_recovers_vehicle_friction_and_offsets(estimator):
    z, tr = _z(estimator, "magic-formula", NAMES)
    covered = int((np.abs(z) <= 2).sum())
    assert covered >= 30, f"{estimator}: |z| <= 2 in {covered} of 36: {np.round(z, 1)}"
    assert np.isfinite(z).all() and not tr.final.health.diverged.any()
    # mu is learnt on this drive (it nears the limit): its std shrinks well below the prior's 30 %
    std_mu = tr.theta_std[-1][:, NAMES.index("mu")] / tr.theta[-1][:, NAMES.index("mu")]
    assert np.median(std_mu) < 0.15
    # negative control: the linear-tyre filter (full layout, the same offsets estimated) on the same logs
    zl, _ = _z(estimator, "linear", ("m", "Cx", "Cy", "b_r", "b_ay"))
    assert (np.abs(zl[:, 1]) <= 2).sum() <= 1, f"linear tyres cover Cx: {np.round(zl[:, 1], 1)}"
    assert np.abs(zl[:, 1]).min() > np.abs(z[:, 1]).max()


def _mf_log(tmp_path, friction=0.6, duration=8.0, seed=3):
    from estimators.analysis.logs import write_log

    sim = simulate("four-wheel", "double-lane-change", {"m": 1600.0}, seeds=1, seed=seed, duration=duration,
                   tyre="magic-formula", friction=friction, sensor="imu")
    t = np.concatenate([[0.0], sim.t])
    u = np.concatenate([sim.u[:, 0], sim.u[-1:, 0]])
    z = np.concatenate([sim.z0[:1], sim.z[:, 0]])
    return write_log(tmp_path / f"mf{seed}.csv", t, u, z, sensor="imu"), sim


def test_compare_tyres_prefers_magic_formula_on_a_magic_formula_log(tmp_path, out_json):
    """``estimate --compare-tyres``: on a log of a Magic-Formula plant near its limit (friction 0.6, a double lane
    change) the marginal likelihood of the Magic-Formula filter is larger (by far more than the one parameter it
    has more could buy: a gain > 10); the linear filter's own log-likelihood is reported too. Negative control: the
    plant's tyres linear (the estimators' model), where the data give the Magic-Formula filter no such gain."""
    from estimators.apps.cli import main

    path, _ = _mf_log(tmp_path)
    argv = ["estimate", "--data", str(path), "--sensor", "imu", "--compare-tyres", "--estimate", "m,Cx,Cy,mu",
            "--json"]
    assert main(argv) == 0
    out = out_json()
    ll = out["compare_tyres"]["log_likelihood"]
    assert out["compare_tyres"]["preferred"] == "magic-formula" and ll["magic-formula"] - ll["linear"] > 10
    assert out["magic-formula"]["backend"] == "numpy" and out["magic-formula"]["tyre"] == "magic-formula"
    assert "mu" in out["magic-formula"]["final"] and "mu" not in out["linear"]["final"]
    # negative control: a linear plant
    from estimators.analysis.logs import compare_tyres, write_log

    sim = simulate("four-wheel", "double-lane-change", {"m": 1600.0}, seeds=1, seed=3, duration=8.0, sensor="imu")
    t = np.concatenate([[0.0], sim.t])
    lin = write_log(tmp_path / "lin.csv", t, np.concatenate([sim.u[:, 0], sim.u[-1:, 0]]),
                    np.concatenate([sim.z0[:1], sim.z[:, 0]]), sensor="imu")
    res = compare_tyres(lin, sensor="imu", estimate=("m", "Cx", "Cy", "mu"), crlb=False)
    assert res["gain"] < 10


def test_estimate_and_run_take_the_estimator_tyre(tmp_path, out_json):
    from estimators.apps.cli import main

    path, _ = _mf_log(tmp_path, duration=3.0)
    assert main(["estimate", "--data", str(path), "--sensor", "imu", "--tyre", "magic-formula", "--estimate",
                 "m,mu,b_r", "--init", "b_r=-0.001", "--known", "b_ay=0", "--json"]) == 0
    out = out_json()
    assert set(out["final"]) == {"m", "mu", "b_r"} and out["backend"] == "numpy"
    assert set(out["crlb_std"]) == {"m", "mu", "b_r"}          # the full layout's bound (tests/test_fisher_full.py)
    assert main(["estimate", "--data", str(path), "--sensor", "imu", "--estimate", "mu"]) == 2   # linear: no mu
    assert main(["run", "--tyre", "magic-formula", "--friction", "0.7", "--estimator-tyre", "magic-formula",
                 "--estimate", "m,mu", "--duration", "1", "--sensor", "imu", "--json"]) == 0
    out = out_json()
    assert out["estimator_tyre"] == "magic-formula" and out["backend"] == "numpy" and out["true"]["mu"] == 0.7
    assert set(out["crlb_std"]) == {"m", "mu"} and out["crlb_std"]["m"] > 0
    assert main(["run", "--model", "kinematic", "--estimator-tyre", "magic-formula"]) == 2




@pytest.mark.parametrize("estimator", ["jukf", "jekf"])
def test_latent_input_keeps_the_promise_where_noisy_inputs_break_it(estimator):
    """Input noise (slips 0.002, steering 0.1 deg) on the plant (the env's ``input_noise``; the estimator gets the
    measured inputs). Told the noise, the joint filters' latent input keeps ``m, Cx, Cy`` within 2 std (at least 16
    of 18 intervals: a calibrated filter fails that with probability 4 %); not told (today's filter, the negative
    control), the same logs are beyond 3 std in most runs. ``input_noise=0`` is today's filter exactly."""
    z, (told, tr) = noisy_input_check(estimator)
    assert (np.abs(told) <= 2).sum() >= 16, np.round(told, 1)
    # the joint filters' latent input runs compiled (tests/test_compiled_full.py: equal to the reference to 1e-9)
    assert tr.final.u.shape == (6, 5) and (tr.final.u_std > 0).all() and tr.backend == default_backend()
    not_told, _ = z()
    assert (np.abs(not_told) > 3).any(axis=1).sum() >= 3, np.round(not_told, 1)
    zero, _ = z(input_noise=0.0)
    np.testing.assert_array_equal(zero, not_told)


def test_input_noise_refused_where_there_is_no_latent_input():
    import estimators
    from estimators.core.arguments import ArgumentError

    with pytest.raises(ArgumentError, match="no latent input yet"):
        estimators.make("pf-ukf", input_noise=0.002)
    estimators.make("pf-ukf", input_noise=0.0)


def test_input_noise_from_the_cli_and_the_sweep_settings(tmp_path, out_json):
    import estimators
    from estimators.apps.cli import main
    from estimators.core.arguments import ArgumentError
    from vehicle_env.models import make_model

    path, _ = _mf_log(tmp_path, duration=2.0)
    assert main(["estimate", "--data", str(path), "--sensor", "imu", "--estimator", "jukf", "--input-noise",
                 "0.002,0.002,0.002,0.002,0.0017", "--json", "--no-crlb"]) == 0
    assert np.isfinite(out_json()["log_likelihood"])
    assert main(["estimate", "--data", str(path), "--sensor", "imu", "--estimator", "pf-ukf", "--input-noise",
                 "0.002"]) == 2   # pf-ukf: none
    assert main(["run", "--estimator", "jekf", "--input-noise", "0.002", "--estimator-input-noise", "0.002",
                 "--duration", "1", "--json"]) == 0
    assert np.isfinite(out_json()["log_likelihood"])
    assert main(["run", "--estimator", "pf-ukf", "--estimator-input-noise", "0.002", "--duration", "1"]) == 2
    m = make_model("four-wheel")
    estimators.get("jukf").check_settings({"input_noise": 0.002, "input_walk": 1e-4}, m)
    with pytest.raises(ArgumentError, match="no latent input"):
        estimators.get("pf-ukf").check_settings({"input_noise": 0.002}, m)
    estimators.get("dukf").check_settings({"input_noise": 0.002}, m)


def test_mu_std_says_when_the_drive_never_nears_the_limit():
    """A gentle drive (steering 0.004 rad at 20 m/s: lateral acceleration ~0.5 m/s^2, far from the limit) tells the
    filter nothing about the friction: mu's reported std stays at its prior (30 %, within a tenth of it) and the truth
    (0.8) lies within it; on a drive near the limit (0.05 rad, friction 0.6: the negative control) the same filter
    learns mu to a few percent."""
    import estimators
    from vehicle_env.defaults import measurement_noise, process_noise
    from vehicle_env.models import make_model

    m = make_model("four-wheel", tyre="magic-formula", sensor="imu")
    out = {}
    for amp, mu in ((0.004, 0.8), (0.05, 0.6)):
        rng = np.random.default_rng(0)
        theta = m.theta_from({"m": 1600.0, "mu": mu})
        x = np.array([20.0, 0, 0, 0, 0, 0])[:m.nx]
        est = estimators.make("jukf", tyre="magic-formula", sensor="imu", estimate=("m", "Cx", "Cy", "mu"))
        est.reset(x0=x, x_std0=0.1)
        for k in range(1000):
            u = np.array([0.004, 0.004, 0, 0, amp * np.sin(2 * np.pi * 0.5 * k * 0.01)])
            x = m.step(x, u, theta) + rng.normal(0, process_noise("four-wheel"))
            e = est.step(u, m.measure(x, u, theta) + rng.normal(0, measurement_noise("four-wheel", "imu")))
        out[amp] = (float(e.params["mu"][0]), float(e.params_std["mu"][0]))
    mu_g, sd_g = out[0.004]
    assert abs(sd_g / mu_g - 0.3) < 0.03 and abs(mu_g - 0.8) < sd_g
    mu_l, sd_l = out[0.05]
    assert sd_l / mu_l < 0.05 and abs(mu_l - 0.6) < 3 * sd_l


def test_latent_steering_follows_a_chirp_and_its_readings_stay_white():
    """The whiteness false alarms of ``calibrate --options on`` (a third of the joint filters' healthy runs): on a
    steering chirp (0.05 -> 1 Hz) the latent input's walk measured from the inputs' second differences was the
    floor (those are noise at 100 Hz), the latent steering lagged the chirp's fast end and the ``ay``
    innovations, the sharpest view of the steering, were correlated. With the walk of :func:`input_walk_from`
    (the inputs' own likelihood, window by window) the runs end white; the negative control, the same filter with
    the second-difference estimate's floor, ends correlated (Ljung-Box over the last 10 s)."""
    from estimators.filters.latent import input_walk_from

    sim = simulate("four-wheel", "chirp", {"b_r": 0.005, "b_ay": 0.05}, seeds=2, seed=5, sensor="imu", duration=20.0,
                   tyre="magic-formula", input_noise=NOISE, param_ranges=RANGES)
    init = {n: np.zeros(2) if n in ("b_r", "b_ay") else np.broadcast_to(sim.all_params[n], (2,)) * 1.1 for n in NAMES}

    def health(walk):
        tr = runs.estimate(sim, "jukf", init=init, estimate_names=NAMES, tyre="magic-formula", layout="full",
                           input_noise=NOISE, input_walk=walk)
        return tr.final.health

    h = health(input_walk_from(sim.u_measured, NOISE))
    assert not h.correlated.any() and not h.diverged.any(), (h.whiteness, h.whiteness_high)
    # the replaced estimate (the robust variance of the second differences less 6 s^2) is noise: it returned its
    # floor, 0.05 sqrt(1.5) x the noise std, or about 0.6 x, by the draw of the noise (the floor on the chirps of
    # the calibration's seed 3)
    old = 0.05 * np.sqrt(1.5) * np.asarray(NOISE)
    assert health(old).correlated.all()
