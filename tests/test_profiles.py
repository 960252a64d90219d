"""Synthetic profiles, the Profile container, recorded files, rollout and the ``profiles`` CLI listing."""

from __future__ import annotations

import numpy as np
import pytest

from vehicle_env.models import make_model
from vehicle_env.models.tyre import LINEAR_SLIP_ANGLE_LIMIT, slip_angles
from vehicle_env.params import VehicleParams
from vehicle_env.profiles import (BUILTIN_PROFILES, Profile, list_profiles, load_profile, make_profile, rollout,
                                  save_profile)
from vehicle_env.profiles.synthetic import four_wheel_speed_plan

P = VehicleParams()
THETA_FW = make_model("four-wheel").theta_from(P)


def simulate(profile: Profile, model_name: str, theta) -> np.ndarray:
    """Noise-free states after each step ``(T, nx)`` from ``profile.initial_state`` with model.step."""
    model = make_model(model_name, dt=profile.dt)
    x = profile.initial_state.copy()
    out = np.empty((profile.n_samples, x.size))
    for k in range(profile.n_samples):
        x = model.step(x, profile.u[k], theta)
        out[k] = x
    return out


@pytest.fixture(scope="module")
def fw_profiles():
    return {name: make_profile(name, "four-wheel") for name in BUILTIN_PROFILES}


@pytest.fixture(scope="module")
def kin_profiles():
    return {name: make_profile(name, "kinematic") for name in BUILTIN_PROFILES}


def test_list_and_unknown_names():
    names = list_profiles()
    for n in ("constant", "step-steer", "sine-steer", "chirp", "double-lane-change", "multisine",
              "highway:roundabout-v0", "highway:racetrack-v0"):
        assert n in names and names[n]
    with pytest.raises(ValueError, match="nope.*double-lane-change"):
        make_profile("nope", "kinematic")
    with pytest.raises(ValueError, match="'bike'"):
        make_profile("chirp", "bike")
    with pytest.raises(ValueError, match="speed"):
        make_profile("chirp", "kinematic", speed=(10, 5))


def test_shapes_defaults_and_vectorised_evaluation(kin_profiles, fw_profiles):
    for profs, model, nu, nx, dur, dt in ((kin_profiles, "kinematic", 2, 4, 100.0, 0.1),
                                          (fw_profiles, "four-wheel", 5, 3, 60.0, 0.01)):
        for name, p in profs.items():
            assert p.name == name and p.model == model
            assert p.u.shape == (round(dur / dt), nu) and p.initial_state.shape == (nx,)
            assert p.duration == pytest.approx(dur) and p.dt == dt
            assert isinstance(p.metadata, dict) and p.metadata["profile"] == name
            t = np.arange(p.n_samples) * p.dt            # grid times computed as products
            tt = np.cumsum(np.full(p.n_samples, p.dt)) - p.dt  # and as float sums (round-off)
            np.testing.assert_array_equal(p(t), p.u)
            np.testing.assert_array_equal(p(tt), p.u)
            for k in (0, 7, p.n_samples - 1):
                assert p(float(t[k])).shape == (nu,)
                np.testing.assert_array_equal(p(float(t[k])), p.u[k])
            # zero-order hold inside a sample, hold beyond the ends
            np.testing.assert_array_equal(p(t[3] + 0.6 * p.dt), p.u[3])
            np.testing.assert_array_equal(p(-1.0), p.u[0])
            np.testing.assert_array_equal(p(1e4), p.u[-1])
            assert p(np.array([[0.0, 1.0]])).shape == (1, 2, nu)


def test_determinism_under_seed():
    a = make_profile("multisine", "kinematic", seed=3)
    b = make_profile("multisine", "kinematic", seed=3)
    c = make_profile("multisine", "kinematic", seed=4)
    np.testing.assert_array_equal(a.u, b.u)
    assert not np.allclose(a.u[:, 0], c.u[:, 0])
    np.testing.assert_array_equal(make_profile("chirp", "four-wheel", duration=2.0).u,
                                  make_profile("chirp", "four-wheel", duration=2.0).u)


def test_kinematic_profiles_bounds(kin_profiles):
    for name, p in kin_profiles.items():
        x = simulate(p, "kinematic", [P.lf, P.lr])
        assert 5.0 <= x[:, 3].min() and x[:, 3].max() <= 20.0, name
        assert np.abs(p.u[:, 0]).max() <= 0.1 + 1e-12, name
        assert np.abs(p.u[:, 1]).max() < 1.0, name     # mild speed variation
        assert np.ptp(x[:, 3]) > 5.0, name             # ... but a real one


def test_double_lane_change_offset_kinematic(kin_profiles):
    p = kin_profiles["double-lane-change"]
    x = simulate(p, "kinematic", [P.lf, P.lr])
    L = p.metadata["dlc_course_m"]
    s = x[:, 0] % L
    lane = (s > 15 + 30 + 2) & (s < 15 + 30 + 25 - 2)     # the offset lane of ISO 3888-1 (minus 2 m margins)
    back = s > 15 + 30 + 25 + 30 + 5                        # exit straight
    assert lane.sum() > 20 and back.sum() > 5
    # reference offset 3.5 m; the path follower settles within 0.2 m (its lag through the 30 m transitions)
    assert np.abs(x[lane, 1] - 3.5).max() < 0.2
    assert np.abs(x[back, 1]).max() < 0.2
    assert x[-1, 0] > 3 * L                                 # several manoeuvres in 100 s


def test_four_wheel_profiles_in_band_and_linear_range(fw_profiles):
    for name, p in fw_profiles.items():
        x = simulate(p, "four-wheel", THETA_FW)
        assert 10.0 <= x[:, 0].min() and x[:, 0].max() <= 35.0, name
        assert np.ptp(x[:, 0]) > 10.0, name                # the speed varies (m identifiable through drag)
        # slip angles recomputed from the simulated states (model-independent formula, paper eq. 10)
        xs = np.vstack([p.initial_state, x[:-1]])
        aF, aR = slip_angles(xs[:, 0], xs[:, 1], xs[:, 2], p.u[:, 4], P.lf, P.lr)
        assert max(np.abs(aF).max(), np.abs(aR).max()) < LINEAR_SLIP_ANGLE_LIMIT, name
        v = np.hypot(x[:, 0], x[:, 1])
        assert np.all(np.abs(p.u[:, 4][v > 19.0]) <= 0.05 + 1e-12), name
        np.testing.assert_array_equal(p.u[:, 2:4], 0.0)   # front-wheel drive
        assert np.abs(p.u[:, :2]).max() < 0.05             # small slip ratios
        # the noise-free model follows the plan: the offline driver is dead-beat on the same RK4 step
        # (secant residual ~1e-6 m/s); 1e-3 m/s leaves room for round-off only
        vr = p.signals["v_ref"][1:]
        assert np.abs(v[:-1] - vr).max() < 1e-3, name
        assert name == "constant" or np.abs(p.u[:, 4]).max() > 0.01, name


def test_driver_matches_four_wheel_model_and_simple_conversion():
    from vehicle_env.profiles.driver import four_wheel_inputs
    from vehicle_env.models.tyre import slips_for_acceleration

    T, dt = 300, 0.01
    t = np.arange(T) * dt
    delta = 0.03 * np.sin(2 * t)
    v_ref = 20 + 0.5 * t
    a_ref = np.full(T, 0.5)
    u, x, _ = four_wheel_inputs(delta, v_ref, a_ref, dt, P)
    # its internal fast RK4 is the model's step
    model = make_model("four-wheel", dt=dt)
    np.testing.assert_allclose(model.step(x[:-1], u, THETA_FW), x[1:], rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.hypot(x[1:, 0], x[1:, 1]), v_ref + a_ref * dt, atol=1e-6)
    # without steering, the tracking slips are the inverse tyre model Fx = m a + CA vx^2
    u0, x0, _ = four_wheel_inputs(np.zeros(T), v_ref, a_ref, dt, P)
    np.testing.assert_allclose(u0[:, :4], slips_for_acceleration(a_ref, x0[:-1, 0], P.m, P.Cx, P.CA), rtol=1e-3)
    us, _, _ = four_wheel_inputs(delta, v_ref, a_ref, dt, P, conversion="simple")
    np.testing.assert_allclose(us[:, :4], slips_for_acceleration(a_ref, v_ref, P.m, P.Cx, P.CA))
    ur, _, _ = four_wheel_inputs(np.zeros(T), v_ref, a_ref, dt, P, drive="all")
    np.testing.assert_allclose(ur[:, 0], ur[:, 3])


def test_speed_plan_coast_phase_matches_analytic_drag():
    # coasting, v' = -CA v^2 / m has the closed form 1/v = 1/v0 + CA t / m
    dt = 0.01
    v, a, phase = four_wheel_speed_plan(6000, dt, P)
    assert set(np.unique(phase)) == {0, 1, 2, 3}
    starts = np.nonzero((phase == 1) & (np.roll(phase, 1) != 1))[0]
    assert len(starts) >= 2
    k0 = starts[0]
    n = int(np.sum(phase[k0:k0 + 1000] == 1))
    t = np.arange(n) * dt
    expected = 1.0 / (1.0 / v[k0] + P.CA * t / P.m)
    np.testing.assert_allclose(v[k0:k0 + n], expected, rtol=1e-9)
    # period of the cycle 15-25 s
    assert 15.0 <= (starts[1] - starts[0]) * dt <= 25.0
    # a is the exact mean acceleration of each step
    np.testing.assert_allclose(v[1:], v[:-1] + a[:-1] * dt, rtol=1e-12)


def test_profile_validation():
    with pytest.raises(ValueError, match="shape"):
        Profile("x", "kinematic", np.zeros((3, 5)), 0.1, [0, 0, 0, 1])
    with pytest.raises(ValueError, match="initial_state"):
        Profile("x", "four-wheel", np.zeros((3, 5)), 0.1, [0, 0, 0, 1])
    with pytest.raises(ValueError, match="non-finite"):
        Profile("x", "kinematic", np.array([[0.0, np.nan]]), 0.1, [0, 0, 0, 1])
    p = Profile("x", "kinematic", np.zeros((3, 2)), 0.1, [0, 0, 0, 1])
    with pytest.raises(ValueError, match="finite"):
        p(np.nan)


@pytest.mark.parametrize("suffix", [".csv", ".npz"])
def test_recorded_round_trip(tmp_path, suffix):
    p = make_profile("chirp", "four-wheel", duration=1.5)
    path = save_profile(p, tmp_path / f"prof{suffix}")
    q = load_profile(path)
    assert (q.name, q.model, q.dt) == (p.name, p.model, p.dt)
    np.testing.assert_array_equal(q.u, p.u)
    np.testing.assert_array_equal(q.initial_state, p.initial_state)
    assert q.metadata == p.metadata and set(q.signals) == set(p.signals)
    for k in p.signals:
        np.testing.assert_array_equal(q.signals[k], p.signals[k])
    r = make_profile(str(path), "four-wheel")
    np.testing.assert_array_equal(r.u, p.u)
    with pytest.raises(ValueError, match="four-wheel inputs and cannot drive the kinematic"):
        make_profile(str(path), "kinematic")


def test_plain_csv_and_bad_files(tmp_path):
    f = tmp_path / "drive.csv"
    t = np.arange(20) * 0.05
    np.savetxt(f, np.column_stack([t, 0.01 * np.ones(20), np.zeros(20), 12 * np.ones(20)]), delimiter=",",
               header="t,delta,a,v", comments="")
    p = make_profile(str(f), "kinematic")
    assert p.model == "kinematic" and p.dt == pytest.approx(0.05) and p.initial_state[3] == 12.0
    np.testing.assert_allclose(p(0.5), [0.01, 0.0])
    g = tmp_path / "bad.csv"
    np.savetxt(g, np.column_stack([[0, 0.1, 0.3], [0, 0, 0], [0, 0, 0]]), delimiter=",", header="t,delta,a",
               comments="")
    with pytest.raises(ValueError, match="uniformly spaced"):
        load_profile(g)
    h = tmp_path / "cols.csv"
    np.savetxt(h, np.column_stack([[0, 0.1], [0, 0]]), delimiter=",", header="t,foo", comments="")
    with pytest.raises(ValueError, match="foo"):
        load_profile(h)
    with pytest.raises(ValueError, match="does not exist"):
        make_profile(str(tmp_path / "missing.npz"), "kinematic")
    with pytest.raises(ValueError, match="suffix"):
        save_profile(p, tmp_path / "x.txt")


def _bad_files(tmp_path):
    """(file name, content writer, what the one-line error must say)."""
    good = make_profile("chirp", "kinematic", duration=1.0)
    meta_ok = '{"name": "x", "model": "kinematic", "dt": 0.1, "metadata": {}}'

    def text(s):
        return lambda p: p.write_text(s, encoding="utf-8")

    def npz(**arrays):
        return lambda p: np.savez(p, **arrays)

    def truncated_npz(p):
        save_profile(good, p)
        data = p.read_bytes()
        p.write_bytes(data[: len(data) // 2])

    def npy_renamed(p):
        with open(p, "wb") as fh:
            np.save(fh, np.zeros(3))

    u, x0 = np.zeros((3, 2)), np.zeros(4)
    return [
        ("cell.csv", text("t,delta,a\n0,0,0\n0.1,abc,0\n0.2,0,0\n"), r"line 3, column 'delta': 'abc' is not a number"),
        ("ragged.csv", text("t,delta,a\n0,0,0\n0.1,0\n0.2,0,0\n"), r"line 3: 2 values for the 3 columns"),
        ("notes.csv", text("Shopping list\nmilk and eggs\n"), r"not a profile CSV.*line 1.*time column 't'"),
        ("binary.csv", lambda p: p.write_bytes(bytes(range(256))), "not a text file"),
        ("empty.csv", text(""), "is empty"),
        ("comments.csv", text("# nothing here\n\n"), "is empty"),
        ("header.csv", text("t,delta,a\n"), "no data rows"),
        ("json.csv", text("# vehicle-estimation-profile {oops\nt,delta,a\n0,0,0\n"), "metadata is not valid JSON"),
        ("nan_t.csv", text("t,delta,a\n0,0,0\nnan,0,0\n"), "time column has a non-finite value at sample 1"),
        ("garbage.npz", lambda p: p.write_bytes(b"this is not a zip archive"), "not an NPZ archive"),
        ("empty.npz", lambda p: p.write_bytes(b""), "not an NPZ archive"),
        ("cut.npz", truncated_npz, "NPZ archive|cannot be read"),
        ("single.npz", npy_renamed, "single array"),
        ("missing.npz", npz(x=np.zeros(3)), r"lacks the array\(s\) \['u', 'initial_state', 'metadata'\]"),
        ("badjson.npz", npz(u=u, initial_state=x0, metadata=np.array("{not json")), "metadata is not valid JSON"),
        ("nokeys.npz", npz(u=u, initial_state=x0, metadata=np.array('{"name": "x"}')), r"lacks \['model', 'dt'"),
        ("numeric_meta.npz", npz(u=u, initial_state=x0, metadata=np.zeros(2)), "one JSON string"),
        ("model.npz", npz(u=u, initial_state=x0, metadata=np.array(meta_ok.replace("kinematic", "bike"))),
         "unknown model 'bike'"),
        ("shape.npz", npz(u=np.zeros((3, 5)), initial_state=x0, metadata=np.array(meta_ok)), "u must have shape"),
    ]


def test_bad_profile_files_raise_one_line_naming_the_file(tmp_path):
    import warnings

    for name, write, match in _bad_files(tmp_path):
        path = tmp_path / name
        write(path)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            with pytest.raises(ValueError, match=match) as exc:
                load_profile(path)
        msg = str(exc.value)
        assert caught == [], (name, [str(w.message) for w in caught])      # e.g. numpy's "Empty input file"
        assert "\n" not in msg and repr(str(path)) in msg, (name, msg)
        for numpy_text in ("could not convert", "allow_pickle", "loadtxt", "inhomogeneous", "Traceback"):
            assert numpy_text not in msg, (name, msg)
        with pytest.raises(ValueError, match=match):                       # the same through make_profile
            make_profile(str(path), "kinematic")


def test_csv_comments_and_blank_lines_are_ignored(tmp_path):
    f = tmp_path / "commented.csv"
    f.write_text("# a drive recorded by hand\n\nt,delta,a\n0,0.01,0  # start\n\n0.1,0.02,0.5\n0.2,0.03,0\n")
    p = load_profile(f)
    np.testing.assert_array_equal(p.u, [[0.01, 0.0], [0.02, 0.5], [0.03, 0.0]])
    assert p.dt == pytest.approx(0.1)


def test_rollout_kinematic_alignment():
    p = make_profile("sine-steer", "kinematic", duration=5.0)
    ro = rollout("KinematicBicycle-v0", p, seed=0)
    T = 50
    assert ro.t.shape == (T,) and ro.u.shape == (T, 2) and ro.z.shape == (T, 4) and ro.x.shape == (T, 4)
    np.testing.assert_allclose(ro.t, (np.arange(T) + 1) * 0.1)
    np.testing.assert_allclose(ro.u, p(ro.t - 0.1))          # u[k] applied over [t[k]-dt, t[k]]
    np.testing.assert_allclose(ro.x0, p.initial_state)
    assert not ro.terminated and not ro.truncated and ro.reason == ""
    assert ro.params["lf"] == 1.5
    # the true states follow the noise-free model up to the process noise random walk
    # (std per step 0.01 m: after 50 steps 0.07 m; 6 sigma = 0.45 m; speed 0.01*sqrt(50)*6 = 0.45 m/s)
    x = simulate(p, "kinematic", [1.5, 1.5])
    assert np.abs(ro.x[:, :2] - x[:, :2]).max() < 0.45 and np.abs(ro.x[:, 3] - x[:, 3]).max() < 0.45
    ro2 = rollout("KinematicBicycle-v0", p, seed=0)
    np.testing.assert_array_equal(ro.z, ro2.z)
    ro3 = rollout("KinematicBicycle-v0", p, seed=0, steps=7, initial_state=[1.0, 2.0, 0.0, 9.0])
    assert ro3.n_steps == 7 and ro3.x0[0] == 1.0
    with pytest.raises(ValueError, match="kinematic profile"):
        rollout("FourWheelVehicle-v0", p)


def test_rollout_four_wheel_follows_plan():
    p = make_profile("sine-steer", "four-wheel", duration=20.0)
    ro = rollout("FourWheelVehicle-v0", p, seed=1)
    assert ro.n_steps == 2000 and not ro.terminated
    # env = the same model + process noise 5e-4 m/s per step on vx: a random walk of std
    # 5e-4 * sqrt(2000) = 0.022 m/s (drag only damps it); 0.15 m/s is ~7 sigma
    v = np.hypot(ro.x[:, 0], ro.x[:, 1])
    assert np.abs(v[:-1] - p.signals["v_ref"][1:]).max() < 0.15
    np.testing.assert_allclose(ro.u, p.u)


def test_cli_lists_profiles(capsys):
    from estimators.apps.cli import main

    assert main(["profiles"]) == 0
    out = capsys.readouterr().out
    for n in list_profiles():
        assert n in out
    with pytest.raises(SystemExit) as e:
        main(["profiles", "--help"])
    assert e.value.code == 0
    with pytest.raises(SystemExit) as e:
        main(["profiles", "record", "--help"])
    assert e.value.code == 0
