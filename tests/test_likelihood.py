"""``Estimate.log_likelihood``: the cumulative marginal log-likelihood of every built-in filter.

Oracles that are not this package's code: scipy's multivariate normal density of each step's innovation
(recomputed from the filter's own innovation and covariance), filterpy's ``log_likelihood`` of the UKF / EKF
on the augmented state (the joint EKF: a Kalman filter on the linearised model, whose likelihood filterpy computes
from its own ``y`` and ``S``), dynamax's ``marginal_loglik`` terms of the same joint UKF (``peers`` extra)."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

import estimators
from estimators.core.innovations import Innovation

from _sim import simulate
from test_joint import filterpy_steps

PRIOR = {"m": 1500.0, "Cx": 1.7e5, "Cy": 4.5e4}
FILTERS = ["jukf", "jekf", "dukf", "dekf", "dukf-paper", "dekf-paper", "pf-ukf"]


def _capture(est):
    """Every ``_step``'s returned innovation and acceptance, recorded (the numpy reference)."""
    seen = []
    inner = est._step

    def step(u, z, observed, param_on):
        out = inner(u, z, observed, param_on)
        seen.append((out[4], observed.copy(), np.asarray(out[3]).copy()))
        return out

    est._step = step
    return seen


def _direct(innov: Innovation, observed, accepted, b):
    """log N(y; 0, S) of run ``b`` on its observed channels by scipy (0 when rejected or nothing observed)."""
    obs = observed[b] & accepted[b]
    if not obs.any():
        return 0.0
    return float(multivariate_normal(mean=np.zeros(obs.sum()), cov=innov.S[b][np.ix_(obs, obs)]).logpdf(
        innov.y[b][obs]))


@pytest.mark.parametrize("name", [n for n in FILTERS if n != "pf-ukf"])
def test_log_likelihood_is_the_sum_of_the_innovation_densities(name):
    """The numpy reference: the cumulative log-likelihood is the sum of scipy's Gaussian densities of the innovations the
    filter reports, over the observed channels; a missing channel and a whole missing measurement contribute their
    observed channels / nothing, a gated outlier nothing; the compiled backend gives the same number (1e-9)."""
    B = 2
    d = simulate("four-wheel", seeds=(0, 1), duration=1.5)
    z = np.array(d.z)
    z[5, 0, 1] = np.nan
    z[7, 1] = np.nan
    z[9, 0] = 1e6
    ests = [estimators.make(name, batch_size=B, backend=be) for be in ("numpy", "numba")]
    for e in ests:
        e.reset(x0=d.x[0], theta0=PRIOR)
    seen = _capture(ests[0])
    total = np.zeros(B)
    for k in range(d.u.shape[0]):
        a = ests[0].step(d.u[k], z[k])
        b = ests[1].step(d.u[k], z[k])
        innov, obs, acc = seen[-1]
        step = np.array([_direct(innov, obs, acc, r) for r in range(B)])
        if k == 7:
            assert step[1] == 0.0
        if k == 9:
            assert not acc[0] and step[0] == 0.0
        total += step
        np.testing.assert_allclose(a.log_likelihood, total, rtol=1e-10)
        np.testing.assert_allclose(b.log_likelihood, a.log_likelihood, rtol=1e-9)
    assert a.health.rejected[0] == 1 and np.isfinite(a.log_likelihood).all()


def test_pf_ukf_log_likelihood_is_its_particle_estimate():
    """pf-ukf: ``log sum_i w_i N(y_i; 0, S)`` with the previous normalised weights; with the particles all at the same
    parameters the mixture is one Gaussian, the density of the state UKF's own innovation (scipy)."""
    d = simulate("four-wheel", seeds=(0,), duration=1.0)
    est = estimators.make("pf-ukf", num_particles=20, batch_size=1, backend="numpy")
    est.reset(x0=d.x[0], theta0=PRIOR, theta_std0=1e-12, seed=1)
    seen = _capture(est)
    total = 0.0
    for k in range(d.u.shape[0]):
        e = est.step(d.u[k], d.z[k])
        innov, obs, acc = seen[-1]
        total += _direct(innov, obs, acc, 0)       # S_mix = S when the particles coincide
        np.testing.assert_allclose(e.log_likelihood[0], total, rtol=1e-6)
    wide = estimators.make("pf-ukf", num_particles=20, batch_size=1, backend="numpy")
    wide.reset(x0=d.x[0], theta0=PRIOR, theta_std0=0.3, seed=1)
    ew = wide.filter(d.u, d.z)
    assert np.isfinite(ew.log_likelihood).all() and ew.log_likelihood[-1, 0] != pytest.approx(total, rel=1e-3)


@pytest.mark.parametrize("model_name,sensor", [("four-wheel", "full-state"), ("four-wheel", "imu"),
                                               ("kinematic", "full-state")])
def test_jukf_log_likelihood_equals_filterpys(model_name, sensor):
    """The joint UKF (default backend) against filterpy's UKF on the augmented state: the sum of filterpy's
    ``log_likelihood`` after every update."""
    ll = 0.0
    for _, e, f in filterpy_steps("jukf", model_name, sensor, alpha=0.7):
        ll += f.log_likelihood
        np.testing.assert_allclose(e.log_likelihood[0], ll, rtol=1e-9)


def test_jekf_log_likelihood_equals_filterpys():
    ll = 0.0
    for _, e, f in filterpy_steps("jekf", "four-wheel", "full-state"):
        ll += f.log_likelihood
        np.testing.assert_allclose(e.log_likelihood[0], ll, rtol=1e-9)


def test_dynamax_marginal_loglik_equals_the_joint_ukfs():
    """The same joint UKF in dynamax (``peers`` extra): the sum of the log-likelihoods of dynamax's
    ``_condition_on`` (what its ``unscented_kalman_filter`` sums into ``marginal_loglik``) equals ours to 1e-6."""
    from estimators.apps.bench.peers import PEER_OPTIONS, dynamax_problem, peers_available

    why = peers_available()
    if why is not None:
        pytest.skip(why)
    import jax.numpy as jnp

    from estimators.apps.bench.data import synthetic_four_wheel_data
    from estimators.apps.bench.dynamax_ukf import build_loglik
    from estimators.apps.experiments.paper import PAPER_GUESS

    _, us, zs = synthetic_four_wheel_data(600, 1, seed=2)
    est = estimators.make("jukf", model="four-wheel", batch_size=1, gate_alpha=None, **PEER_OPTIONS)
    est.reset(theta0=PAPER_GUESS)
    a0, P0 = np.concatenate([est.x[0], est.phi[0]]), np.array(est.Pa[0])
    loglik = build_loglik(dynamax_problem(est))
    seq = est.filter(us, zs)
    ours = float(seq.log_likelihood[-1, 0])
    theirs = float(loglik(jnp.asarray(a0), jnp.asarray(P0), jnp.asarray(us[:, 0]), jnp.asarray(zs[:, 0])))
    np.testing.assert_allclose(ours, theirs, rtol=1e-6)
    # the negative control: one reading off by 3 std changes the likelihood far beyond the tolerance
    zb = np.array(zs)
    zb[300, 0, 2] += 3 * np.sqrt(est.R[0, 2, 2])
    off = float(loglik(jnp.asarray(a0), jnp.asarray(P0), jnp.asarray(us[:, 0]), jnp.asarray(zb[:, 0])))
    assert abs(off - ours) > 1e-3 * abs(ours)
