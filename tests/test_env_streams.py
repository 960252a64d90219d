"""Per-run random streams: row i of the native vector env is the single env seeded s + i, exactly.

The reference is Gymnasium's own ``SyncVectorEnv`` of single envs (seeds ``s, s+1, ...`` on reset, next-step
autoreset that resets a finished sub-env instead of stepping it), with noise and domain randomisation on and
episodes that end at different times in different rows.
"""

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import SyncVectorEnv

from vehicle_env.envs import (FourWheelVehicleEnv, FourWheelVehicleVectorEnv, KinematicBicycleEnv,
                              KinematicBicycleVectorEnv)
from vehicle_env.params import ALL_PARAM_NAMES

N = 6
# four-wheel: from 6 m/s, hard braking in some rows ends the episode below min_speed 4 m/s after 20-36 steps
# (depending on the drawn mass), the others truncate after 40 steps
FW = dict(cls=(FourWheelVehicleVectorEnv, FourWheelVehicleEnv),
          kwargs=dict(initial_state=[6.0, 0.0, 0.0], min_speed=4.0, max_episode_steps=40,
                      param_ranges={"m": (1200.0, 2200.0), "Cy": (4e4, 6e4)}),
          base=np.array([[-0.02] * 4 + [0.0], [-0.015] * 4 + [0.05], [0.01, 0.01, 0, 0, 0.1], [0.0] * 5,
                         [0.005, 0.005, 0, 0, -0.2], [-0.03] * 4 + [0.0]]))
# kinematic: from 985 m/s, accelerating rows leave the 1000 m/s sensor range (terminated) after 30-100 steps,
# the others truncate after 60
KIN = dict(cls=(KinematicBicycleVectorEnv, KinematicBicycleEnv),
           kwargs=dict(initial_state=[0.0, 0.0, 0.0, 985.0], max_episode_steps=60,
                       param_ranges={"lf": (1.2, 1.8), "lr": (1.2, 1.8)}),
           base=np.array([[0.1, 5.0], [-0.1, 3.0], [0.2, 1.5], [0.0, 0.0], [0.3, -2.0], [0.05, 4.0]]))


def _actions(case, steps, seed=0):
    rng = np.random.default_rng(seed)
    base = case["base"]
    return base * (1.0 + 0.2 * rng.standard_normal((steps,) + base.shape))


def _assert_same(native, sync, where):
    for k, (a, b) in enumerate(zip(native, sync)):
        if isinstance(a, dict):
            for key in ("state", "t", "applied_action", "action_clipped", "termination_reason"):
                np.testing.assert_array_equal(a[key], b[key], err_msg=f"{where}: info[{key!r}]")
            for name in ALL_PARAM_NAMES:
                np.testing.assert_array_equal(a["params"][name], b["params"][name], err_msg=f"{where}: {name}")
        else:
            np.testing.assert_array_equal(a, b, err_msg=f"{where}: output {k}")


@pytest.mark.parametrize("case", [FW, KIN], ids=["four-wheel", "kinematic"])
def test_native_vector_env_equals_sync_vector_env_of_single_envs(case):
    vcls, scls = case["cls"]
    native = vcls(num_envs=N, **case["kwargs"])
    sync = SyncVectorEnv([lambda: scls(**case["kwargs"]) for _ in range(N)])
    steps = 300
    acts = _actions(case, steps)
    _assert_same(native.reset(seed=42), sync.reset(seed=42), "reset")
    ends = {"terminated": [], "truncated": []}
    for k in range(steps):
        if k == 150:        # a reset without seed continues every row's generator, in both
            _assert_same(native.reset(), sync.reset(), "reset without seed")
        out_n, out_s = native.step(acts[k]), sync.step(acts[k])
        _assert_same(out_n, out_s, f"step {k}")
        for key, flags in (("terminated", out_n[2]), ("truncated", out_n[3])):
            ends[key] += [(k, i) for i in np.flatnonzero(flags)]
    sync.close()
    # the comparison covered what it is about: many autoresets, both kinds of end, at different times per row
    assert len(ends["terminated"]) >= 10 and len(ends["truncated"]) >= 5, ends
    first_end = {}
    for k, i in sorted(ends["terminated"] + ends["truncated"]):
        first_end.setdefault(i, k)
    assert len(set(first_end.values())) >= 3, first_end


@pytest.mark.parametrize("case", [FW, KIN], ids=["four-wheel", "kinematic"])
def test_row_i_is_the_single_env_seeded_s_plus_i_whatever_the_batch(case):
    vcls, scls = case["cls"]
    kw = dict(case["kwargs"], max_episode_steps=None, min_speed=None) if vcls is FourWheelVehicleVectorEnv \
        else dict(case["kwargs"], max_episode_steps=None)
    kw.pop("initial_state")                                   # plain cruising: no episode ends here
    acts = _actions(case, 30, seed=1) * 0.2
    big = vcls(num_envs=N, **kw)
    obs, info = big.reset(seed=7)
    small = vcls(num_envs=2, **kw)                          # rows 3, 4 of the big batch as rows 0, 1
    obs2, info2 = small.reset(seed=10)
    singles = [scls(**kw) for _ in range(N)]
    first = [s.reset(seed=7 + i) for i, s in enumerate(singles)]
    for i, (o, inf) in enumerate(first):
        np.testing.assert_array_equal(o, obs[i])
        assert inf["params"] == {n: v[i] for n, v in info["params"].items()}
    np.testing.assert_array_equal(obs2, obs[3:5])
    for k in range(30):
        obs, _, _, _, info = big.step(acts[k])
        obs2, _, _, _, info2 = small.step(acts[k, 3:5])
        np.testing.assert_array_equal(obs2, obs[3:5])
        np.testing.assert_array_equal(info2["state"], info["state"][3:5])
        for i, s in enumerate(singles):
            o, _, _, _, inf = s.step(acts[k, i])
            np.testing.assert_array_equal(o, obs[i])
            np.testing.assert_array_equal(inf["state"], info["state"][i])
    assert len({tuple(r) for r in obs.round(6)}) == N                 # the rows' noise differs


def test_seed_lists_and_fresh_entropy():
    kw = FW["kwargs"]
    native = FourWheelVehicleVectorEnv(num_envs=3, **kw)
    sync = SyncVectorEnv([lambda: FourWheelVehicleEnv(**kw) for _ in range(3)])
    _assert_same(native.reset(seed=[11, 3, 7]), sync.reset(seed=[11, 3, 7]), "reset(seed=list)")
    a = np.tile(FW["base"][2], (3, 1))
    for k in range(5):
        _assert_same(native.step(a), sync.step(a), f"step {k}")
    # None in a list keeps that row's generator (SyncVectorEnv: reset(seed=None) of that sub-env)
    _assert_same(native.reset(seed=[None, 5, None]), sync.reset(seed=[None, 5, None]), "reset(seed=[None, 5, None])")
    sync.close()
    with pytest.raises(ValueError, match="one seed per run"):
        native.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="non-negative"):
        native.reset(seed=-1)
    # seed=None on a new env: fresh entropy per row (rows differ, and two envs differ)
    a, b = (FourWheelVehicleVectorEnv(num_envs=3, **kw).reset()[1]["params"]["m"] for _ in range(2))
    assert len(set(a)) == 3 and not np.array_equal(a, b)


def test_per_row_noise_rows_draw_only_what_they_use():
    """Rows with different noise levels (some all zero) against SyncVectorEnv of singles configured like each
    row: a row without process noise but with measurement noise must not consume process-noise numbers
    (else its later measurement noise would differ); an autoresetting row draws no process noise."""
    meas = np.array([[0.1, 0.1, 0.01], [0.1, 0.1, 0.01], [0.0, 0.0, 0.0], [0.3, 0.0, 0.02]])
    proc = np.array([[5e-4, 5e-4, 1e-4], [0.0, 0.0, 0.0], [1e-3, 0.0, 0.0], [0.0, 0.0, 0.0]])
    m = np.array([1300.0, 1500.0, 1900.0, 2100.0])
    kw = dict(FW["kwargs"], param_ranges={"Cy": (4e4, 6e4)})
    native = FourWheelVehicleVectorEnv(num_envs=4, params={"m": m}, measurement_noise=meas, process_noise=proc,
                                       **kw)
    sync = SyncVectorEnv([lambda i=i: FourWheelVehicleEnv(params={"m": m[i]}, measurement_noise=meas[i],
                                                          process_noise=proc[i], **kw) for i in range(4)])
    acts = _actions(FW, 120, seed=3)[:, [0, 1, 5, 2]]
    _assert_same(native.reset(seed=0), sync.reset(seed=0), "reset")
    resets = 0
    for k in range(120):
        out_n = native.step(acts[k])
        _assert_same(out_n, sync.step(acts[k]), f"step {k}")
        resets += int(np.sum(out_n[2] | out_n[3]))
    sync.close()
    assert resets >= 6


def test_single_env_streams_rederived_on_seed_and_continued_without():
    env = FourWheelVehicleEnv(param_ranges={"m": (1400, 2000)})
    a = np.array([0.01, 0.01, 0.0, 0.0, 0.02])
    first = [env.reset(seed=5)[0]] + [env.step(a)[0] for _ in range(3)]
    again = [env.reset(seed=5)[0]] + [env.step(a)[0] for _ in range(3)]
    np.testing.assert_array_equal(first, again)
    cont = env.reset()[0]                               # no seed: the streams go on, the draws differ
    assert not np.array_equal(cont, first[0])
    env.np_random = np.random.default_rng(5)            # a new generator (e.g. assigned): new streams from it
    np.testing.assert_array_equal(env.reset()[0], first[0])
    with pytest.raises(gym.error.ResetNeeded):
        FourWheelVehicleEnv().step(a)


def test_draws_are_the_generator_and_its_child_stream_in_order():
    """Against numpy itself: the hidden parameters are default_rng(s).uniform(low, high) in ALL_PARAM_NAMES
    order; the noise is the child normal stream of default_rng(s), nz numbers per observation (reset
    included), nx per step of process noise, and nothing for a noise that is all zero."""
    from vehicle_env.streams import child_generators

    s, T = 9, 10
    ranges = {"Cy": (4e4, 6e4), "m": (1400.0, 2000.0)}                 # given out of order on purpose
    for meas, proc in ((0.1, 0.0), (0.0, [1e-3, 2e-3, 5e-4])):
        env = FourWheelVehicleEnv(param_ranges=ranges, measurement_noise=meas, process_noise=proc)
        model = env.model
        obs, info = env.reset(seed=s)
        g = np.random.default_rng(s)
        assert [info["params"]["m"], info["params"]["Cy"]] == g.uniform([1400.0, 4e4], [2000.0, 6e4]).tolist()
        normals = child_generators(np.random.default_rng(s))[0].standard_normal(3 * (T + 1))
        a = np.array([0.01, 0.01, 0.0, 0.0, 0.02])
        res, x = [obs - info["state"]], info["state"]
        for _ in range(T):
            obs, _, _, _, info = env.step(a)
            res.append(obs - info["state"] if meas else info["state"] - model.step(x, a, env.theta))
            x = info["state"]
        std = np.broadcast_to(meas if meas else proc, (3,))
        got = (np.array(res) / std)[0 if meas else 1:].ravel()          # no process noise before the first step
        # (residual of values ~20 divided by a std >= 5e-4: round-off ~1e-11 at most)
        np.testing.assert_allclose(got, normals[:got.size], rtol=0, atol=1e-9)


def test_observe_draws_measurement_noise_only_for_the_selected_rows():
    """``VehicleSim.observe(streams, rows)``: the selected rows get the next numbers of their own child normal
    stream, the others a noise-free reading and no draw (their next reading takes the numbers they skipped)."""
    from vehicle_env.envs import FourWheelSim, SimConfig
    from vehicle_env.streams import RowStreams, child_generators

    sim = FourWheelSim(3, SimConfig(measurement_noise=0.1))
    gens = [np.random.default_rng(40 + i) for i in range(3)]
    sim.reset_rows(None, gens)
    streams = RowStreams(gens)
    clean = sim.observe(RowStreams(gens), np.zeros(3, dtype=bool))     # nothing selected: the exact reading
    z1 = sim.observe(streams, np.array([True, False, True]))
    z2 = sim.observe(streams)
    normals = [child_generators(np.random.default_rng(40 + i))[0].standard_normal(6) for i in range(3)]
    np.testing.assert_array_equal(z1[1], clean[1])
    for i, picks in ((0, [slice(0, 3), slice(3, 6)]), (1, [None, slice(0, 3)]), (2, [slice(0, 3), slice(3, 6)])):
        for z, pick in zip((z1, z2), picks):
            if pick is not None:
                np.testing.assert_allclose(z[i] - clean[i], 0.1 * normals[i][pick], rtol=0, atol=1e-12)
