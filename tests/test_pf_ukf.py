"""Liu-West PF + UKF: resampling against filterpy, the Liu-West kernel, convergence, robustness."""

from __future__ import annotations

import numpy as np
import pytest
from filterpy.monte_carlo import multinomial_resample as fp_multinomial
from filterpy.monte_carlo import stratified_resample as fp_stratified
from filterpy.monte_carlo import systematic_resample as fp_systematic

import estimators
from estimators.core.health import SwitchOff
from estimators.filters.pf_ukf.filter import LiuWestPFUKF
from estimators.filters.pf_ukf.resampling import (RESAMPLERS, liu_west_shrinkage, resample_indices,
                                                  systematic_resample)

from _pf_sim import simulate_four_wheel, simulate_kinematic

from estimators.apps.experiments.paper import PAPER_GUESS  # the paper's initial guess (section III.C)


# ------------------------------------------------------------------ resampling vs filterpy
def test_batched_systematic_resample_equals_filterpy_per_run():
    rng = np.random.default_rng(0)
    B, M = 40, 257
    w = rng.gamma(0.3, size=(B, M))            # very uneven weights
    w[3] = 0.0
    w[3, 17] = 1.0                              # a degenerate run
    w[5, ::2] = 0.0                             # many zero weights (ties in the cumulative sum)
    w /= w.sum(axis=1, keepdims=True)
    offsets = np.empty(B)
    expected = np.empty((B, M), dtype=int)
    for b in range(B):
        np.random.seed(100 + b)
        expected[b] = fp_systematic(w[b])      # filterpy draws one np.random.random() offset
        np.random.seed(100 + b)
        offsets[b] = np.random.random()
    np.testing.assert_array_equal(systematic_resample(w, offsets), expected)


def _uneven_weights(B=30, M=211, seed=0):
    rng = np.random.default_rng(seed)
    w = rng.gamma(0.3, size=(B, M))
    w[3] = 0.0
    w[3, 17] = 1.0                              # a degenerate run
    w[5, ::2] = 0.0                             # ties in the cumulative sum
    return w / w.sum(axis=1, keepdims=True)


@pytest.mark.parametrize("method, fp", [("stratified", fp_stratified), ("multinomial", fp_multinomial)])
def test_batched_resamplers_equal_filterpy_given_the_same_uniforms(method, fp, monkeypatch):
    """filterpy draws its uniforms from numpy.random.random; fed the same uniforms, ours gives its indices."""
    import filterpy.monte_carlo.resampling as fpr

    w = _uneven_weights()
    B, M = w.shape
    u = np.random.default_rng(1).random((B, M))
    expected = np.empty((B, M), dtype=int)
    for b in range(B):
        monkeypatch.setattr(fpr, "random", lambda n, b=b: u[b, :n])
        expected[b] = fp(w[b])
    np.testing.assert_array_equal(resample_indices(w, method, u), expected)


def test_residual_resampling_is_the_textbook_one():
    """floor(M w) deterministic copies, the rest multinomial on the residuals M w - floor(M w) (Liu & Chen 1998).
    filterpy's residual_resample uses w - floor(M w) (its issue #290), so it is not the oracle here: the
    deterministic part is checked exactly and the random part's counts against their expectation."""
    w = _uneven_weights(B=6, M=50)
    M = w.shape[1]
    rng = np.random.default_rng(2)
    n_draws = 4000
    counts = np.zeros_like(w)
    floor = np.floor(M * w)
    for _ in range(n_draws // 50):
        u = rng.random((50 * 6, M))
        idx = resample_indices(np.repeat(w, 50, axis=0), "residual", u)
        c = np.stack([np.bincount(r, minlength=M) for r in idx]).reshape(6, 50, M)
        assert np.all(c >= floor[:, None, :])                          # every deterministic copy is there
        counts += c.sum(axis=1)
    mean = counts / n_draws
    # E[count] = M w exactly; the random part is multinomial with R draws: var <= R p (1 - p) <= R / 4
    R = M - floor.sum(axis=1, keepdims=True)
    sd = np.sqrt(R * 0.25 / n_draws)
    assert np.all(np.abs(mean - M * w) <= 5 * sd + 1e-12)


def test_per_run_resampling_streams_do_not_depend_on_the_batch():
    """pf-ukf with B = 3 equals three runs alone, seeded s + i, for every resampler (the same draws)."""
    from _sim import simulate, run

    d = simulate("four-wheel", seeds=(0, 1, 2), duration=0.5)
    for method in RESAMPLERS:
        kw = dict(num_particles=40, resampler=method, resample_threshold=0.9)
        together = estimators.make("pf-ukf", batch_size=3, **kw)
        together.reset(x0=d.x[0], theta0=PAPER_GUESS, seed=5)
        e3 = run(together, d)
        for b in range(3):
            alone = estimators.make("pf-ukf", batch_size=1, **kw)
            alone.reset(x0=d.x[0, b:b + 1], theta0=PAPER_GUESS, seed=5 + b)
            e1 = run(alone, type(d)(d.u[:, b:b + 1], d.z[:, b:b + 1], d.x[:, b:b + 1], d.theta))
            np.testing.assert_allclose(e3.theta[b], e1.theta[0], rtol=1e-12, err_msg=method)
            np.testing.assert_allclose(e3.theta_cov[b], e1.theta_cov[0], rtol=1e-10, atol=1e-300, err_msg=method)


def test_unknown_resampler_is_rejected():
    with pytest.raises(ValueError, match="resampler"):
        LiuWestPFUKF("kinematic", resampler="bogus")
    with pytest.raises(ValueError, match="delta"):
        LiuWestPFUKF("kinematic", delta=0.2)


# ------------------------------------------------------------------ Liu-West kernel
def test_shrinkage_formula():
    # Liu & West (2001): a = (3 delta - 1) / (2 delta), h^2 = 1 - a^2
    a, h2 = liu_west_shrinkage(0.98)
    assert a == pytest.approx(1.94 / 1.96) and h2 == pytest.approx(1 - (1.94 / 1.96) ** 2)
    assert liu_west_shrinkage(1.0) == (1.0, 0.0)


def test_kernel_move_preserves_mean_and_covariance():
    """The kernel mixture sum w_i N(a phi_i + (1-a) phi_bar, h^2 V) has mean phi_bar and covariance V
    (a^2 V + h^2 V = V). With 20000 particles the sample moments match to a few percent (std error of a
    variance ~ sqrt(2/N) = 1 %)."""
    B, M = 2, 20000
    est = LiuWestPFUKF("four-wheel", batch_size=B, num_particles=M, delta=0.8, min_rel_spread=0.0)
    est.reset(theta_std0=0.2, seed=1)
    rng = np.random.default_rng(2)
    w = rng.uniform(0.2, 1.0, (B, M))
    w /= w.sum(1, keepdims=True)
    est.logw = np.log(w)
    mean0 = np.einsum("bm,bmk->bk", w, est.particles)
    d = est.particles - mean0[:, None]
    V0 = np.einsum("bm,bmi,bmj->bij", w, d, d)
    est._resample_move(np.array([True, False]), w)
    new = est.particles[0]
    np.testing.assert_allclose(new.mean(0), mean0[0], atol=0.05 * np.sqrt(np.diag(V0[0])).max())
    np.testing.assert_allclose(np.cov(new.T), V0[0], atol=0.05 * np.abs(V0[0]).max())
    assert np.allclose(est.logw[0], -np.log(M))       # resampled run: uniform weights
    np.testing.assert_array_equal(est.logw[1], np.log(w[1]))  # run not resampled: untouched


# ------------------------------------------------------------------ robustness and API
def test_registered_name_missing_channels_and_switch_off():
    data = simulate_four_wheel(None, steps=300, batch=2, seed=5)
    est = estimators.make("pf-ukf", model="four-wheel", batch_size=2, num_particles=64,
                          switch_off=SwitchOff(rel_std=10.0, hold=0.5))
    assert isinstance(est, LiuWestPFUKF)
    est.reset(x0=data.x0, seed=0)
    z = data.z.copy()
    z[::3, 0, 1] = np.nan                       # run 0 misses vy every third step
    z[50:60, 1, :] = np.nan                     # run 1 misses everything for 0.1 s
    frozen = None
    for i in range(300):
        e = est.step(data.u[i], z[i])
        assert np.all(np.isfinite(e.x)) and np.all(np.isfinite(e.theta))
        if frozen is None and not e.health.param_filter_on.any():
            frozen = (est.particles.copy(), est.logw.copy())
    assert e.health.missing[0] == 100 and e.health.missing[1] == 30
    # switched off after 0.5 s (rel std below 1000 %): particles and weights frozen from then on
    assert np.all(np.isfinite(e.health.switch_off_time)) and np.all(e.health.switch_off_time < 0.6)
    np.testing.assert_array_equal(est.particles, frozen[0])
    np.testing.assert_array_equal(est.logw, frozen[1])


def test_reset_is_seeded():
    data = simulate_kinematic(None, steps=20, batch=1, seed=0)
    out = []
    for _ in range(2):
        est = LiuWestPFUKF("kinematic", num_particles=50)
        est.reset(seed=7)
        for i in range(20):
            e = est.step(data.u[i], data.z[i])
        out.append(e.theta)
    np.testing.assert_array_equal(out[0], out[1])
