"""The estimator API of every built-in estimator: unambiguous per-run arguments, clear errors, gating,
per-row resets, and "B runs together equal the B runs alone" at B == nx (where shape guesses used to fail)."""

from __future__ import annotations

import numpy as np
import pytest

import estimators
from estimators.apps.experiments.paper import PAPER_GUESS
from _sim import run, simulate

ALL = ["dekf", "dukf", "pf-ukf", "jekf", "jukf"]
FAST = {"pf-ukf": {"num_particles": 60}}
#: B == nx for each model: four-wheel nx = 3 (and k = 3 parameters), kinematic nx = 4
CASES = [("four-wheel", 3, ("m", "Cx", "Cy")), ("kinematic", 4, ("lf", "lr"))]


def _make(name, model="four-wheel", B=1, **kw):
    return estimators.make(name, model=model, batch_size=B, **{**FAST.get(name, {}), **kw})


def _sub(d, b):
    return type(d)(d.u[:, b:b + 1], d.z[:, b:b + 1], d.x[:, b:b + 1], d.theta)


@pytest.mark.parametrize("name", ALL)
@pytest.mark.parametrize("model, B, names", CASES)
def test_batch_of_nx_runs_equals_the_runs_alone(name, model, B, names):
    """Per-run priors (dict of (B,) arrays), per-run prior std ((B, k)), per-run x0/x_std0 ((B, nx)), per-run
    measurement noise ((B, nz)) and seeds: row b of the batch equals the run alone to 1e-12."""
    d = simulate(model, seeds=tuple(range(B)), duration=1.0 if model == "four-wheel" else 10.0)
    true = {"m": 1700.0, "Cx": 1.5e5, "Cy": 5e4, "lf": 1.5, "lr": 1.5}
    scale = np.linspace(0.8, 1.25, B)
    theta0 = {n: true[n] * scale for n in names}                      # one prior per run, by name
    theta_std0 = np.linspace(0.2, 0.4, B)[:, None] * np.ones(len(names))
    x_std0 = np.linspace(0.1, 0.5, B)[:, None] * np.ones(d.x.shape[2])
    nz = d.z.shape[2]
    noise = (np.linspace(1.0, 1.5, B)[:, None] * (np.array([0.1, 0.1, 0.01]) if model == "four-wheel"
                                                  else np.array([0.5, 0.5, 0.01, 0.1])))
    assert noise.shape == (B, nz)
    together = _make(name, model, B, estimate=names, measurement_noise=noise)
    e0 = together.reset(x0=d.x[0], x_std0=x_std0, theta0=theta0, theta_std0=theta_std0, seed=11)
    want = np.stack([theta0[n] for n in names], axis=1)
    if name == "pf-ukf":     # the particle mean: within 5 standard errors of the prior (log-normal, 60 particles)
        np.testing.assert_array_less(np.abs(np.log(e0.theta / want)), 5 * 0.4 / np.sqrt(60))
    else:
        np.testing.assert_allclose(e0.theta, want, rtol=1e-12)
    et = run(together, d)
    assert not et.health.repairs.any()
    for b in range(B):
        alone = _make(name, model, 1, estimate=names, measurement_noise=noise[b])
        alone.reset(x0=d.x[0, b], x_std0=x_std0[b], theta0={n: theta0[n][b] for n in names},
                    theta_std0=theta_std0[b], seed=11 + b)
        ea = run(alone, _sub(d, b))
        np.testing.assert_allclose(et.theta[b], ea.theta[0], rtol=1e-12)
        np.testing.assert_allclose(et.x[b], ea.x[0], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(et.theta_cov[b], ea.theta_cov[0], rtol=1e-9, atol=1e-300)


@pytest.mark.parametrize("name", ALL)
def test_bad_arguments_name_the_offender(name):
    with pytest.raises(ValueError, match="measurement_noise.*-1"):
        _make(name, measurement_noise=-1)
    with pytest.raises(ValueError, match="process_noise.*-1"):
        _make(name, process_noise=-1)
    with pytest.raises(ValueError, match="either process_noise.*or process_cov"):
        _make(name, process_noise=0.1, process_cov=np.eye(3))
    with pytest.raises(ValueError, match="measurement_cov must be positive definite"):
        _make(name, measurement_cov=np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="param_noise"):
        _make(name, param_noise=[1e-3, -1e-3, 0.0])
    with pytest.raises(ValueError, match=r"cannot estimate.*'mass'"):
        _make(name, estimate=("m", "mass"))
    with pytest.raises(ValueError, match="more than once"):
        _make(name, estimate=("m", "m"))
    with pytest.raises(ValueError, match="empty"):
        _make(name, estimate=())
    assert _make(name, estimate="Cx").param_names == ("Cx",)            # a string is one name, not letters
    est = _make(name, B=2)
    with pytest.raises(RuntimeError, match="before reset"):
        est.step(np.zeros((2, 5)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match=r"theta0 of 'm'.*run 1.*-1"):
        est.reset(theta0={"m": np.array([1500.0, -1.0])})
    with pytest.raises(ValueError, match=r"theta0\['Cx'\] must be a scalar or have shape \(2,\)"):
        est.reset(theta0={"Cx": np.ones(3)})
    with pytest.raises(ValueError, match="theta0: unknown name"):
        est.reset(theta0={"lf": 1.0})
    with pytest.raises(ValueError, match="either x_std0"):
        est.reset(x_std0=1.0, P0=np.eye(3))
    with pytest.raises(ValueError, match="P0 must be a covariance matrix of shape"):
        est.reset(P0=np.ones((2, 3)))                                   # std given as a covariance: refused
    with pytest.raises(ValueError, match="seed"):
        est.reset(seed=-1)
    est.reset()
    with pytest.raises(ValueError, match="z is None"):
        est.step(np.zeros((2, 5)), None)
    with pytest.raises(ValueError, match=r"z must have shape \(2, 3\).*only when batch_size == 1"):
        est.step(np.zeros((2, 5)), np.zeros(3))
    with pytest.raises(ValueError, match=r"u must have shape \(2, 5\)"):
        est.step(np.zeros(5), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="input u must be finite.*run 1.*'delta'"):
        est.step(np.array([[0.0] * 5, [0.0] * 4 + [np.nan]]), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="use NaN"):
        est.step(np.zeros((2, 5)), np.array([[20.0, 0, 0], [np.inf, 0, 0]]))


@pytest.mark.parametrize("name", ALL)
def test_one_absurd_observation_is_gated(name):
    """A single 1e12 reading leaves the state where the prediction put it, is counted as rejected, and the
    filter goes on to match the same filter that simply missed that measurement."""
    d = simulate("four-wheel", seeds=(0,), duration=1.0)
    bad_z = np.array(d.z[:, 0])
    bad_z[50] = [1e12, -1e12, 1e12]
    miss_z = np.array(d.z[:, 0])
    miss_z[50] = np.nan
    out = []
    for z in (bad_z, miss_z):
        est = _make(name)
        est.reset(x0=d.x[0, 0], theta0=PAPER_GUESS, seed=3)
        for k in range(d.u.shape[0]):
            e = est.step(d.u[k, 0], z[k])
            assert np.all(np.abs(e.x) < 1e3)
        out.append(e)
    gated, missed = out
    assert gated.health.rejected[0] == 1 and missed.health.rejected[0] == 0
    assert not gated.health.diverged[0]
    np.testing.assert_allclose(gated.theta, missed.theta, rtol=1e-12)
    np.testing.assert_allclose(gated.x, missed.x, rtol=1e-12)


@pytest.mark.parametrize("name", ALL)
def test_estimates_handed_out_never_change(name):
    d = simulate("four-wheel", seeds=(0, 1), duration=0.3)
    est = _make(name, B=2)
    est.reset(x0=d.x[0], seed=0)
    first = est.step(d.u[0], d.z[0])
    saved = [np.array(a, copy=True) for a in (first.x, first.P, first.theta, first.theta_cov, first.health.nis)]
    z = d.z[1].copy()
    z[1] = np.nan
    for k in range(1, d.u.shape[0]):
        est.step(d.u[k], d.z[k] if k != 1 else z)
    for a, b in zip(saved, (first.x, first.P, first.theta, first.theta_cov, first.health.nis)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", ALL)
def test_reset_of_some_rows_restarts_only_them(name):
    """reset(rows=[1]) gives row 1 a fresh filter (equal to a new estimator started at the same time on the
    same data) and leaves row 0 exactly as if nothing happened."""
    d = simulate("four-wheel", seeds=(0, 1), duration=1.0)
    T = d.u.shape[0]
    half = T // 2
    prior = dict(PAPER_GUESS)
    both = _make(name, B=2)
    both.reset(x0=d.x[0], theta0=prior, seed=4)
    ref0 = _make(name, B=2)
    ref0.reset(x0=d.x[0], theta0=prior, seed=4)
    for k in range(half):
        both.step(d.u[k], d.z[k])
        ref0.step(d.u[k], d.z[k])
    both.reset(rows=[1], x0=d.x[half], theta0={"m": [0.0 + 1500, 1900.0], "Cx": 1.8e5, "Cy": 4e4}, seed=[0, 9])
    fresh = _make(name, B=1)
    fresh.reset(x0=d.x[half, 1], theta0={"m": 1900.0, "Cx": 1.8e5, "Cy": 4e4}, seed=9)
    for k in range(half, T):
        e = both.step(d.u[k], d.z[k])
        r0 = ref0.step(d.u[k], d.z[k])
        f = fresh.step(d.u[k, 1], d.z[k, 1])
    np.testing.assert_allclose(e.theta[0], r0.theta[0], rtol=1e-12)
    np.testing.assert_allclose(e.theta[1], f.theta[0], rtol=1e-12)
    np.testing.assert_allclose(e.x[1], f.x[0], rtol=1e-12, atol=1e-12)
    assert e.health.missing.tolist() == [0, 0]
