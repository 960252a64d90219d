"""Estimators on highway-env scenario profiles: what converges where, and honest uncertainty where nothing can.

The real pipeline (``runs.simulate`` -> ``runs.estimate``) on two recorded scenarios, ``B = 8`` noise
realisations in one batch (vector-env seed 0), scenario seeds fixed:

* ``roundabout-v0`` seed 1 (the default seed 0 crashes at 8.25 s; seed 1 drives 30 s, entry,
  circulation and exit, until the ego leaves the mapped road): strong steering at 5.6-8 m/s.
* ``highway-v0`` seed 1, ``vehicles_count=10`` (5x faster to record, same IDM ego) is a lane change
  or two; seed 3 used here is a *pure straight cruise*: the recorded steering is exactly 0 for 40 s,
  speed 21.4-25 m/s (IDM following).

Tolerances come from the measurements in ``docs/scenarios.md`` (noise seeds 0 and 1 of the vector
env, 8 runs each): each bound is about 2x the worst measured median (never tuned to one seed).

Physics the assertions rest on (facts independent of our estimators):

* kinematic model with ``delta = 0``: ``beta = 0`` and ``psi_dot = 0`` whatever ``lf, lr``, so the
  likelihood does not depend on them at all: an exact Bayesian filter returns its prior;
* four-wheel model: every force is divided by ``m`` and ``J = ((lf + lr) / 2)^2 m``, so only
  ``Cx / m``, ``Cy / m`` and the drag ``CA vx^2 / m`` enter the dynamics; at 8 m/s the drag
  (~0.02 m/s^2) is buried in the noise, hence on the roundabout only the ratios are identifiable;
* the wheelbase ``lf + lr`` sets the yaw rate ``v sin(beta) / lr ~ v delta / (lf + lr)`` (well seen
  with heading noise 0.01 rad), the split only the small side-slip ``beta`` against 0.5 m position
  noise.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from estimators.experiments import runs
from estimators.experiments.paper import PAPER_GUESS
from vehicle_env.profiles import make_profile

pytestmark = pytest.mark.filterwarnings("ignore::DeprecationWarning")

B = 8                      # noise realisations, one batch
NOISE_SEED = 0
ROUNDABOUT = ("roundabout-v0", 1, None)
STRAIGHT_HIGHWAY = ("highway-v0", 3, {"vehicles_count": 10})
KIN_CASES = {"sym": ({"lf": 1.5, "lr": 1.5}, {"lf": 1.05, "lr": 1.95}),      # 30 % off
             "asym": ({"lf": 1.2, "lr": 1.6}, {"lf": 1.56, "lr": 1.12})}     # 30 % off, lf != lr
FW_INIT = PAPER_GUESS            # m 1500, Cx 1.8e5, Cy 4e4 (paper)
PRIOR_REL_STD = 0.3                                # estimators' default relative prior std
#: the prior is log-normal with var(log theta) = log(1 + 0.3^2); the reported (first-order) std is
#: theta * sqrt(var(log theta)) = 0.2937 theta
PRIOR_REPORTED_REL_STD = float(np.sqrt(np.log1p(PRIOR_REL_STD**2)))


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    # a cold cache, as in CI: the recordings (~1 s each) are part of this module's cost
    mp = pytest.MonkeyPatch()
    mp.setenv("VEHICLE_ESTIMATION_CACHE", str(tmp_path_factory.mktemp("hwest_cache")))
    yield
    mp.undo()


_SIMS: dict = {}


def _sim(cache, scenario, model, true):
    key = (scenario[0], model, tuple(sorted(true.items())))
    if key not in _SIMS:
        name, seed, cfg = scenario
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)   # beyond-linear-tyre warning: checked via metadata
            prof = make_profile(f"highway:{name}", model, params=true or None, seed=seed, config=cfg)
        _SIMS[key] = (prof, runs.simulate(model, prof, true, seeds=B, seed=NOISE_SEED))
    return _SIMS[key]


_TRACES: dict = {}


def _estimate(sim, est, init):
    """``runs.estimate`` memoised per (simulation, estimator): two tests read the same 30 s four-wheel run."""
    key = (id(sim), est, tuple(sorted(init.items())))
    if key not in _TRACES:
        _TRACES[key] = runs.estimate(sim, est, init=init)
    return _TRACES[key]


def _true(sim, names):
    return np.array([float(np.broadcast_to(sim.params[n], (B,))[0]) for n in names])


def _final(trace):
    return trace.theta[-1], trace.theta_std[-1]


# --------------------------------------------------------------------------- roundabout-v0
def test_roundabout_profile_is_the_full_drive(cache):
    prof, sim = _sim(cache, ROUNDABOUT, "four-wheel", {})
    assert prof.duration == pytest.approx(30.0)            # seed 1: no crash, ends at the exit
    assert not sim.terminated.any()
    # highway-env's lane-keeping steering (up to its pi/3 clip) drives our linear tyres to ~0.6 rad slip
    # angle: physically beyond the linear range, but the environment simulates the same linear model,
    # so the data are consistent with the filters' model (no model error in these tests)
    assert not prof.metadata["linear_tyre_range"]


@pytest.mark.parametrize("case", list(KIN_CASES))
def test_roundabout_kinematic_wheelbase_converges(cache, case):
    true, init = KIN_CASES[case]
    _, sim = _sim(cache, ROUNDABOUT, "kinematic", true)
    tr = runs.estimate(sim, "dukf", init=init)
    th, _ = _final(tr)
    L_err = np.abs(th.sum(axis=1) / sum(true.values()) - 1.0)
    # measured medians 0.5-0.7 %, worst run 2.0 % (sym/asym, noise seeds 0/1); start 0 % (sym) / 4.3 %
    # (asym) off but the split 30 % off: the wheelbase must converge and stay converged
    assert np.median(L_err) < 0.015, L_err
    assert L_err.max() < 0.04, L_err
    assert not tr.diverged.any()


@pytest.mark.parametrize("case", list(KIN_CASES))
def test_roundabout_kinematic_lf_lr_with_pf_ukf(cache, case):
    # the split lf / (lf + lr) is information-limited on 30 s (side-slip vs 0.5 m position noise).
    # pf-ukf: measured median |error| 2.2-5.4 % (lf, lr), posterior std 4.5-7 %, calibrated
    # (median |error| / std < 1). (dukf/dekf reach only 6-14 % here and are over-confident, see docs.)
    true, init = KIN_CASES[case]
    _, sim = _sim(cache, ROUNDABOUT, "kinematic", true)
    tr = runs.estimate(sim, "pf-ukf", init=init, reset_kwargs={"seed": 0})
    th, sd = _final(tr)
    tv = _true(sim, ("lf", "lr"))
    err = np.abs(th / tv - 1.0)
    assert np.all(np.median(err, axis=0) < 0.10), err          # from 30 % off
    assert np.all(np.median(np.abs(th - tv) / sd, axis=0) < 2.0), np.abs(th - tv) / sd


def test_roundabout_four_wheel_ratios_converge_not_mass(cache):
    _, sim = _sim(cache, ROUNDABOUT, "four-wheel", {})
    tr = _estimate(sim, "dukf", FW_INIT)
    th, sd = _final(tr)
    m, Cx, Cy = _true(sim, ("m", "Cx", "Cy"))
    cx_m = np.abs(th[:, 1] / th[:, 0] / (Cx / m) - 1.0)
    cy_m = np.abs(th[:, 2] / th[:, 0] / (Cy / m) - 1.0)
    # identifiable combinations (all forces / m); the paper guess starts them 35 % / 3 % off.
    # measured medians Cx/m 1.0-1.1 %, Cy/m 0.25-0.45 % (every run, including the flagged ones)
    assert np.median(cx_m) < 0.025, cx_m
    assert np.median(cy_m) < 0.01, cy_m
    # the scale m itself is only weakly identifiable at 8 m/s (drag ~0.02 m/s^2): the three parameters
    # move together; their relative errors agree far better than any one of them is known (measured
    # median |m error| 3.1-4.1 % vs ratios <= 0.3 %)
    rel = th / np.array([m, Cx, Cy]) - 1.0
    assert np.median(np.abs(rel[:, 0])) > 5 * np.median(np.maximum(cx_m, cy_m)), rel


def test_roundabout_four_wheel_mass_confidence_is_flagged(cache):
    """No *silent* false confidence: a run whose m is off by more than 3 std must be flagged diverged.

    m is only weakly identifiable on the roundabout (drag ~0.02 m/s^2): what is required is that every
    run either covers its m error with 3 std or says it is not healthy (``Health.diverged``). Measured
    with the cross-covariance dual filter: |error| / std <= 1.5 on every run. (The classic dual UKF of
    commit 1048757 failed this: it drifted along the scale direction m, Cx, Cy by 20-650 % with a 1.5-5 %
    std, |error| / std 4-25 on 6 of 8 runs, only 3 flagged; see docs/scenarios.md.)
    """
    _, sim = _sim(cache, ROUNDABOUT, "four-wheel", {})
    tr = _estimate(sim, "dukf", FW_INIT)
    th, sd = _final(tr)
    m = _true(sim, ("m",))[0]
    overconfident = np.abs(th[:, 0] - m) > 3 * sd[:, 0]
    assert np.all(tr.diverged[overconfident]), (np.abs(th[:, 0] - m) / sd[:, 0], tr.diverged)


# --------------------------------------------------------------------------- highway-v0 (straight)
def test_straight_highway_has_no_steering(cache):
    prof, sim = _sim(cache, STRAIGHT_HIGHWAY, "kinematic", {})
    assert prof.duration == pytest.approx(40.0)
    assert np.all(prof.u[:, 0] == 0.0)                     # the fact the next tests rest on


@pytest.mark.parametrize("est", ["dukf", "dekf", "pf-ukf"])
@pytest.mark.parametrize("case", list(KIN_CASES))
def test_straight_highway_kinematic_lf_lr_stay_at_prior(cache, case, est):
    # delta = 0: the likelihood is independent of lf, lr, so the exact posterior is the prior. A Gaussian
    # filter must not move at all; the particle filter only by its kernel jitter (measured <= 5.2 %).
    true, init = KIN_CASES[case]
    _, sim = _sim(cache, STRAIGHT_HIGHWAY, "kinematic", true)
    tr = runs.estimate(sim, est, init=init, reset_kwargs={"seed": 0})
    th, sd = _final(tr)
    th0 = np.array([init["lf"], init["lr"]])
    prior_sd = th0 * PRIOR_REPORTED_REL_STD
    moved = np.abs(th / th0 - 1.0)
    # Gaussian filters: exactly unmoved (round-off), std >= prior (the random walk only adds to it);
    # pf-ukf: measured moves <= 5.2 %, std >= 0.92 prior (finite-particle spread of 300 particles)
    tol_move, sd_frac = (1e-9, 1.0 - 1e-9) if est != "pf-ukf" else (0.1, 0.8)
    assert moved.max() < tol_move, moved
    assert np.all(sd >= sd_frac * prior_sd), (sd, prior_sd)
    # consistency: the reported std covers the (prior's) 30 % error
    tv = _true(sim, ("lf", "lr"))
    assert np.all(np.abs(th - tv) < 3 * sd), np.abs(th - tv) / sd


def test_straight_highway_four_wheel_mass_and_cx_not_cy(cache):
    _, sim = _sim(cache, STRAIGHT_HIGHWAY, "four-wheel", {})
    tr = runs.estimate(sim, "dukf", init=FW_INIT)
    th, sd = _final(tr)
    tv = _true(sim, ("m", "Cx", "Cy"))
    err = np.abs(th / tv - 1.0)
    # 21-25 m/s with IDM speed changes: the drag CA vx^2 / m (~0.15 m/s^2) identifies m, then Cx.
    # measured median m 1.4-3.4 %, Cx 0.8-1.1 % (from 12 % / 20 % off)
    assert np.median(err[:, 0]) < 0.07, err
    assert np.median(err[:, 1]) < 0.025, err
    # no steering: vy = r = 0, Cy is (nearly) unobservable; it must stay uncertain (prior 24 % of the
    # true value, measured >= 22 %) and its std must cover its error
    assert np.all(sd[:, 2] / tv[2] > 0.15), sd[:, 2] / tv[2]
    assert np.all(np.abs(th[:, 2] - tv[2]) < 3 * sd[:, 2]), np.abs(th[:, 2] - tv[2]) / sd[:, 2]
    assert not tr.diverged.any()
