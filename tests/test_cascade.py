"""The cascade: lf, lr from the kinematic model, then m, Cx, Cy with lf, lr fixed at the estimate."""

from __future__ import annotations

import numpy as np
import pytest

from estimators.analysis.cascade import CascadeResult, run_cascade
from estimators.core.registry import register
from estimators.filters.dual.ukf import DualUKF
from estimators.apps.experiments.paper import PAPER_GUESS
from vehicle_env.profiles import Profile

#: kinematic phase: 0.3 rad sine steering for 600 s (6000 steps). The lf/lr split is seen only through the
#: side slip in 0.5 m-noise positions; the default 0.1 rad / 100 s sine-steer leaves a posterior std of
#: ~3.5 % (the particle filter's and the dual UKF's own reported std agree), far from the 1-2 % target.
KIN = dict(kinematic_duration=600.0, profile_kwargs=({"amplitude": 0.3}, None))


def _init(lf, lr):
    # lf, lr 30 % off; m, Cx, Cy at the paper's initial guess (12 %, 20 %, 20 % off)
    return {"lf": 1.3 * lf, "lr": 0.7 * lr, **PAPER_GUESS}


@pytest.mark.parametrize("geometry", [{"lf": 1.5, "lr": 1.5}, {"lf": 1.2, "lr": 1.6}])
def test_dukf_cascade_recovers_all_five(geometry):
    """Medians over 10 noise realisations (one batched run each phase) of |relative error|:
    lf, lr < 2 % (measured 0.9-1.3 %; the kinematic phase's posterior std is ~0.7 %, and the worst of the
    10 dual-UKF runs is still 5-7 % off after 600 s);
    m, Cx < 2 % (measured ~0.3 %: they are set by the drag and the slips, which hardly involve lf, lr);
    Cy < 3 % (measured 0.5-1.3 %): the cornering stiffness absorbs the lf, lr error through the yaw moment
    lf F_yF - lr F_yR (the run with lf 5 % off gets Cy ~10 % off), so its tolerance is wider."""
    res = run_cascade(geometry, "dukf", batch_size=10, seed=0, init=_init(**geometry), trace_every=50, **KIN)
    assert isinstance(res, CascadeResult)
    truth = {**geometry, "m": 1700.0, "Cx": 1.5e5, "Cy": 5e4}            # the default vehicle with this geometry
    med = {n: float(np.median(np.abs(res.params[n] / truth[n] - 1.0))) for n in truth}
    assert med["lf"] < 0.02 and med["lr"] < 0.02, med
    assert med["m"] < 0.02 and med["Cx"] < 0.02, med
    assert med["Cy"] < 0.03, med
    # phase 2 really used each run's own phase-1 lf, lr
    np.testing.assert_array_equal(res.four_wheel.known["lf"], res.params["lf"])
    assert res.kinematic.valid.all() and res.four_wheel.valid.all()
    assert res.kinematic.mean.shape == (len(res.kinematic.t), 10, 2)
    assert res.four_wheel.mean.shape == (len(res.four_wheel.t), 10, 3)
    assert res.truth == truth


class _Plugin(DualUKF):
    """A third-party estimator (registered by name, as an entry point would be)."""

    name = "plugin-dukf"


def test_cascade_accepts_registered_plugin_and_per_phase_estimators():
    register("plugin-dukf", _Plugin, overwrite=True)
    res = run_cascade(None, ("plugin-dukf", "pf-ukf"), batch_size=2, seed=1, kinematic_duration=5.0,
                      four_wheel_duration=1.0, estimator_kwargs=(None, {"num_particles": 32}))
    assert res.kinematic.estimator == "plugin-dukf" and res.four_wheel.estimator == "pf-ukf"
    assert res.four_wheel.estimate.health.ess[0] <= 32                  # really the 32-particle filter
    assert set(res.params) == {"lf", "lr", "m", "Cx", "Cy"}
    assert all(v.shape == (2,) and np.all(np.isfinite(v)) for v in res.params.values())


@pytest.mark.parametrize("brake", [0.0, -0.1])
def test_cascade_valid_means_the_episode_lasted_the_whole_phase(brake):
    # from 1.3 m/s, braking with slip -0.1 on all four wheels (~35 m/s^2) takes vx below min_speed = 1 m/s in
    # one step: the four-wheel env terminates, autoresets and the subscription wrapper restarts that row's
    # estimator; after 0.1 s the profile coasts, so at the end every row is in a later, healthy episode.
    # valid must still say False; without braking every row lasts the whole phase
    u = np.zeros((100, 5))
    u[:10, :4] = brake
    prof = Profile("brake-then-coast", "four-wheel", u, 0.01, np.array([1.3, 0.0, 0.0]))
    res = run_cascade(None, "dukf", batch_size=2, seed=0, kinematic_duration=1.0, four_wheel_profile=prof)
    assert res.kinematic.valid.all()
    assert res.four_wheel.valid.tolist() == [brake == 0.0] * 2


def test_cascade_bad_arguments():
    with pytest.raises(ValueError, match="unknown estimator"):
        run_cascade(estimator="nope", kinematic_duration=1.0, four_wheel_duration=0.1)
    with pytest.raises(ValueError, match="init"):
        run_cascade(init={"mass": 1.0}, kinematic_duration=1.0, four_wheel_duration=0.1)
    with pytest.raises(ValueError, match="batch_size"):
        run_cascade(batch_size=0)
