"""highway-env profiles: cross-checks against highway-env's own ego vehicle, conversion, failure modes, cache, CLI."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from vehicle_env.models import make_model
from vehicle_env.profiles import (SCENARIOS, ConversionError, HighwayProfileError, convert, load_profile, make_profile,
                                  record_scenario, rollout)
from vehicle_env.profiles import highway as hw
from vehicle_env.profiles.base import action_bounds

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

FREQ = 20
DURATION = 6.0
LF = LR = hw.HIGHWAY_LENGTH / 2


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    path = tmp_path_factory.mktemp("vecache")
    mp.setenv("VEHICLE_ESTIMATION_CACHE", str(path))
    yield path
    mp.undo()


@pytest.fixture(scope="module")
def raws(cache):
    # highway-v0 with fewer vehicles: the ego's behaviour is the same kind, the simulation 5x faster
    cfg = {"highway-v0": {"vehicles_count": 10}}
    return {s: record_scenario(s, seed=1, duration=DURATION, frequency=FREQ, config=cfg.get(s)) for s in SCENARIOS}


def test_recordings_shape_and_metadata(raws):
    for s, raw in raws.items():
        assert raw.name == f"highway:{s}" and raw.model == "kinematic" and raw.dt == pytest.approx(1 / FREQ)
        md = raw.metadata
        assert md["scenario"] == s and md["seed"] == 1 and md["frequency"] == FREQ and md["raw_recording"]
        assert md["ego_type"] == "IDMVehicle"
        assert set(raw.signals) == {"x", "y", "psi", "v"}
        assert raw.n_samples == DURATION * FREQ or md["truncated_reason"], s
        np.testing.assert_array_equal(raw.initial_state, [raw.signals[k][0] for k in ("x", "y", "psi", "v")])


def _euler(raw, lf=LF, lr=LR):
    """Forward Euler of OUR kinematic ODE at highway-env's step; returns states at t_1..t_N."""
    model = make_model("kinematic")
    x = raw.initial_state.copy()
    out = []
    for k in range(raw.n_samples):
        x = x + raw.dt * model.ode(x, raw.u[k], [lf, lr])
        out.append(x)
    return np.array(out)


def test_equations_identical_to_highway_env(raws):
    # highway-env's Vehicle.step is explicit Euler of the kinematic bicycle with lf = lr = LENGTH/2: our ODE,
    # integrated the same way, must reproduce its recorded trajectory to round-off.
    for s, raw in raws.items():
        ref = np.column_stack([raw.signals[k] for k in ("x", "y", "psi", "v")])[1:]
        ours = _euler(raw)[:-1]
        np.testing.assert_allclose(ours, ref, atol=1e-8, rtol=0, err_msg=s)


def test_rk4_kinematic_model_reproduces_highway_ego(raws):
    """Our RK4 model vs highway-env's Euler: the mismatch is Euler's truncation error, predicted here.

    Over one step h with constant (delta, a): speed is linear in time (both exact), the heading is
    quadratic (RK4 exact; Euler misses a h^2 sin(beta) / (2 lr)), so the heading difference is exactly
    the cumulated E_k = sum a_i h^2 sin(beta_i) / (2 lr). The position's local Euler error is
    h^2/2 (|a| + v |psi_dot|) + O(h^3), and the heading error rotates the displacement by E_k:
    bound B_k = sum_i h^2/2 (|a_i| + v_i |omega_i|) + h v_i |E_i|. We allow 1.2 B for the O(h^3) terms.
    """
    model = make_model("kinematic", dt=1 / FREQ)
    worst = {}
    for s, raw in raws.items():
        ref = np.column_stack([raw.signals[k] for k in ("x", "y", "psi", "v")])[1:]
        x = raw.initial_state.copy()
        ours = []
        for k in range(raw.n_samples):
            x = model.step(x, raw.u[k], [LF, LR])
            ours.append(x)
        ours = np.array(ours)[:-1]
        h = raw.dt
        d, a, v = raw.u[:, 0], raw.u[:, 1], raw.signals["v"]
        sb = np.sin(np.arctan(0.5 * np.tan(d)))
        E = np.cumsum(a * h**2 * sb / (2 * LR))
        np.testing.assert_allclose(ours[:, 3], ref[:, 3], atol=1e-9, err_msg=s)
        np.testing.assert_allclose(ours[:, 2] - ref[:, 2], E[:-1], atol=1e-9, err_msg=s)
        omega = v * sb / LR
        B = np.cumsum(h**2 / 2 * (np.abs(a) + v * np.abs(omega)) + h * v * np.abs(np.concatenate([[0], E[:-1]])))
        err = np.hypot(*(ours[:, :2] - ref[:, :2]).T)
        assert np.all(err <= 1.2 * B[:-1] + 1e-9), (s, err.max(), B.max())
        worst[s] = (err.max(), B[-1])
    print({s: (round(e, 3), round(b, 3)) for s, (e, b) in worst.items()})
    # the bound is not vacuous: on the most curved scenario the mismatch reaches a good part of it
    e, b = max(worst.values())
    assert e > 0.3 * b


def test_kinematic_conversion_and_path_steering(raws):
    lo, hi = action_bounds("kinematic")
    for s in ("racetrack-v0", "roundabout-v0"):
        raw = raws[s]
        block = raw.u.reshape(-1, 2, 2).mean(axis=1)             # window average of two 20 Hz samples
        clipped = np.any((block < lo) | (block > hi))
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", UserWarning)
            kin = convert(raw, "kinematic", params={"lf": LF, "lr": LR})
        assert kin.dt == 0.1 and kin.n_samples == raw.n_samples // 2
        # identity steering for L = 5 m, clipped to the env's action box, and reported when clipped
        np.testing.assert_allclose(kin.u, np.clip(block, lo, hi))
        assert any("clips" in str(w.message) for w in caught) == clipped
        assert (kin.metadata["fraction_steering_clipped"] + kin.metadata["fraction_acceleration_clipped"] > 0) \
            == clipped
    assert np.abs(raws["racetrack-v0"].u).max() > 1.0                # highway-env steers up to pi/3 there
    # the default vehicle (L = 3 m) gets the steering of the same path curvature: smaller angles
    raw = raws["roundabout-v0"]
    block = raw.u.reshape(-1, 2, 2).mean(axis=1)
    kin3 = convert(raw, "kinematic")
    assert kin3.metadata["fraction_steering_clipped"] == 0 and kin3.metadata["fraction_acceleration_clipped"] == 0
    assert np.all(np.abs(kin3.u[:, 0]) <= np.abs(block[:, 0]) + 1e-12)
    x = kin3.initial_state.copy()
    model = make_model("kinematic")
    traj = []
    for k in range(kin3.n_samples):
        x = model.step(x, kin3.u[k], [1.5, 1.5])
        traj.append(x)
    traj = np.array(traj)
    # same curvature -> same path: the 3 m car stays within 1 m of the recorded ego (window averaging of the
    # 20 Hz steering and Euler's drift, both of order h * v * |psi_dot| * t ~ 0.3 m here)
    ref = np.column_stack([kin3.signals["x_ref"], kin3.signals["y_ref"]])[1:]
    assert np.hypot(*(traj[:-1, :2] - ref).T).max() < 1.0


@pytest.fixture(scope="module")
def four_wheel(raws):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return {s: convert(raw, "four-wheel") for s, raw in raws.items()}


def test_four_wheel_env_follows_recorded_speed(raws, four_wheel):
    errors = {}
    for s, prof in four_wheel.items():
        assert prof.model == "four-wheel" and prof.dt == 0.01
        assert prof.initial_state[0] == pytest.approx(raws[s].initial_state[3])
        ro = rollout("FourWheelVehicle-v0", prof, seed=0)
        assert ro.n_steps == prof.n_samples and not ro.terminated, (s, ro.reason)
        v_env = np.hypot(ro.x[:, 0], ro.x[:, 1])
        raw = raws[s]
        # recorded speed at the env's times: highway-env integrates speed += a h exactly, so the trace is
        # piecewise linear between its samples (the last interval ends at x_end)
        v_rec = np.interp(ro.t, np.append(raw.t, raw.duration),
                          np.append(raw.signals["v"], raw.metadata["x_end"][3]))
        err = np.abs(v_env - v_rec)
        errors[s] = err.max()
        if prof.metadata["fraction_slip_at_limit"] == 0:
            # 0.05 m/s: the offline driver's residual (speed feedback 1/s against the steering transients:
            # measured <= 0.01 m/s) plus 3 sigma of the env's process-noise random walk on vx,
            # 3 * 5e-4 * sqrt(600) = 0.037 m/s
            assert err.max() < 0.05, (s, err.max())
        else:
            # where highway-env's steering transients need more than the 0.1 slip ratio (env action box) the
            # driver saturates: the profile says so
            assert not prof.metadata["linear_tyre_range"]
            assert err.max() < 0.3, (s, err.max())
    print({s: round(float(e), 4) for s, e in errors.items()})


def test_linear_tyre_range_reported(raws, cache):
    raw = raws["roundabout-v0"]
    with pytest.warns(UserWarning, match="linear-tyre range"):
        prof = convert(raw, "four-wheel")
    assert prof.metadata["linear_tyre_range"] is False and prof.metadata["max_abs_slip_angle"] > 0.1
    with pytest.raises(ConversionError, match="linear-tyre"):
        convert(raw, "four-wheel", nonlinear="raise")
    cut = convert(raw, "four-wheel", nonlinear="truncate")
    assert "linear-tyre" in cut.metadata["truncated_reason"] and cut.n_samples < prof.n_samples


def test_make_profile_highway_name(raws, cache):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        p = make_profile("highway:roundabout-v0", "four-wheel", duration=DURATION, seed=1, frequency=FREQ)
        q = convert(raws["roundabout-v0"], "four-wheel")
    assert p.name == "highway:roundabout-v0" and p.u.shape[1] == 5 and p.metadata["scenario"] == "roundabout-v0"
    np.testing.assert_array_equal(p.u, q.u)
    with pytest.raises(ValueError, match="foo-v0.*roundabout-v0"):
        make_profile("highway:foo-v0", "kinematic")


def test_cache_hit_does_not_resimulate(raws, cache, monkeypatch):
    def boom(*a, **k):
        raise AssertionError("simulated although cached")

    monkeypatch.setattr(hw, "simulate_scenario", boom)
    again = record_scenario("merge-v0", seed=1, duration=DURATION, frequency=FREQ)
    np.testing.assert_array_equal(again.u, raws["merge-v0"].u)
    for k in raws["merge-v0"].signals:
        np.testing.assert_array_equal(again.signals[k], raws["merge-v0"].signals[k])
    assert again.metadata == raws["merge-v0"].metadata
    with pytest.raises(AssertionError, match="simulated"):
        record_scenario("merge-v0", seed=2, duration=DURATION, frequency=FREQ)
    assert any(cache.rglob("merge-v0_seed1_*.npz"))


def test_early_end_truncates_and_says_so(raws, cache):
    # (runs after intersection-v0 was simulated in this process: its class-attribute changes to highway-env's
    # IDMVehicle must not leak into other scenarios -- the roundabout crash below depends on them)
    from highway_env.vehicle.behavior import IDMVehicle

    assert (IDMVehicle.COMFORT_ACC_MAX, IDMVehicle.COMFORT_ACC_MIN) == (3.0, -5.0)
    crash = record_scenario("roundabout-v0", seed=0, duration=12.0, frequency=FREQ)
    assert "crashed" in crash.metadata["truncated_reason"] and crash.duration < 12.0
    assert crash.metadata["truncated_at"] == pytest.approx(crash.duration)
    end = record_scenario("intersection-v0", seed=0, duration=12.0, frequency=FREQ)
    assert "scenario ended" in end.metadata["truncated_reason"] and end.duration < 12.0


def test_unavailable_values_raise(cache):
    with pytest.raises(HighwayProfileError, match="no planner"):
        hw.simulate_scenario("racetrack-v0", duration=1.0, behaviour="planner")
    with pytest.raises(HighwayProfileError, match="BicycleVehicle"):
        hw.simulate_scenario("racetrack-v0", duration=1.0, config={"action": {"type": "ContinuousAction",
                                                                              "dynamical": True}})
    with pytest.raises(ValueError, match="behaviour"):
        hw.simulate_scenario("merge-v0", duration=1.0, behaviour="nope")


def test_user_policy_discrete_ego():
    # a Gymnasium policy for the discrete-meta-action ego: always IDLE (index 1); the ego's applied
    # low-level steering/acceleration are recorded all the same
    raw = record_scenario("highway-v0", seed=0, duration=2.0, frequency=FREQ, config={"vehicles_count": 5},
                          policy=lambda obs: 1)
    assert raw.metadata["behaviour"] == "policy" and raw.metadata["ego_type"] == "MDPVehicle"
    assert raw.n_samples == 40
    ref = np.column_stack([raw.signals[k] for k in ("x", "y", "psi", "v")])[1:]
    np.testing.assert_allclose(_euler(raw)[:-1], ref, atol=1e-8)


def test_cli_record_round_trip(tmp_path, cache, capsys):
    from estimators.apps.cli import main

    out = tmp_path / "merge.csv"
    assert main(["profiles", "record", "merge-v0", "--seed", "1", "--duration", str(DURATION), "--frequency",
                 str(FREQ), "--out", str(out)]) == 0
    raw = load_profile(out)
    np.testing.assert_array_equal(raw.u, record_scenario("merge-v0", seed=1, duration=DURATION, frequency=FREQ).u)
    with pytest.warns(UserWarning, match="linear-tyre range"):   # merge-v0's initial steering transient
        p = make_profile(str(out), "four-wheel")
    assert p.model == "four-wheel" and p.dt == 0.01
    out2 = tmp_path / "merge_fw.npz"
    assert main(["profiles", "record", "highway:merge-v0", "--seed", "1", "--duration", str(DURATION),
                 "--frequency", str(FREQ), "--model", "four-wheel", "--out", str(out2)]) == 0
    assert load_profile(out2).model == "four-wheel"
    capsys.readouterr()
    assert main(["profiles", "record", "foo-v0", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "foo-v0" in err and "roundabout-v0" in err
    assert main(["profiles", "record", "merge-v0", "--out", str(tmp_path / "x.txt")]) == 2
    assert "x.txt" in capsys.readouterr().err
