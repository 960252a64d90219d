"""The whiteness test of the health monitor (Ljung-Box over the health window, per channel, Bonferroni).

Facts from outside this package: the Ljung-Box formula written out term by term here, the chi-square law of
the statistic of white Gaussian series (its false-alarm rate at a level), a binomial bound on the false-alarm
rate of healthy runs (model = plant, 60 s drives), and negative controls: correlated series and a plant whose
inputs reach the logger 30 ms late must be flagged."""

import numpy as np
import pytest
from scipy.stats import binom, chi2

import estimators
from estimators.analysis import runs
from estimators.core.health import HealthMonitor
from estimators.core.innovations import chronological, ljung_box, whitened
from estimators.core.params import prior_draw
from vehicle_env.params import PASSENGER_CAR_RANGES
from vehicle_env.profiles import make_profile


def _ljung_box_by_hand(e, h):
    """Ljung-Box of one zero-mean series, term by term (the textbook formula, no vector code)."""
    n = len(e)
    c0 = sum(v * v for v in e)
    q = 0.0
    for k in range(1, h + 1):
        ck = sum(e[t] * e[t - k] for t in range(k, n))
        q += (ck / c0) ** 2 / (n - k)
    return n * (n + 2) * q


def test_ljung_box_equals_the_formula():
    rng = np.random.default_rng(0)
    E = rng.standard_normal((3, 50, 2))
    E[1, :, 1] = np.cumsum(E[1, :, 1])          # a random walk: strongly correlated
    Q = ljung_box(E, 7)
    for b in range(3):
        for c in range(2):
            assert Q[b, c] == pytest.approx(_ljung_box_by_hand(E[b, :, c].tolist(), 7), rel=1e-12)
    assert ljung_box(np.zeros((1, 20, 1)), 5)[0, 0] == 0.0      # nothing observed: no evidence


def test_ljung_box_of_white_noise_is_chi_square_and_ar1_is_flagged():
    """4000 white series of the four-wheel whiteness window's length (1000) and 10 lags: the statistic exceeds the
    chi-square(10) 0.99 quantile in about 1 % of them (binomial bounds); AR(1) series with coefficient 0.3 (the
    negative control) exceed it in most."""
    rng = np.random.default_rng(1)
    n, N = 1000, 4000
    white = rng.standard_normal((N, n, 1))
    thr = chi2.isf(0.01, 10)
    k = int((ljung_box(white, 10)[:, 0] > thr).sum())
    assert binom.ppf(1e-4, N, 0.01) <= k <= binom.isf(1e-4, N, 0.01)
    ar = np.empty_like(white[:500])
    ar[:, 0] = white[:500, 0]
    for t in range(1, n):
        ar[:, t] = 0.3 * ar[:, t - 1] + white[:500, t]
    assert (ljung_box(ar, 10)[:, 0] > thr).mean() > 0.7


def test_whitened_innovation_and_ring_order():
    """``e = L^-1 y`` on the used channels (``e' e`` = the NIS), 0 elsewhere; the ring buffer read in time order."""
    rng = np.random.default_rng(2)
    A = rng.standard_normal((2, 3, 3))
    S = A @ np.swapaxes(A, 1, 2) + np.eye(3)
    y = rng.standard_normal((2, 3))
    used = np.array([[True, False, True], [True, True, True]])
    e, logdet = whitened(y, S, used)
    assert e[0, 1] == 0.0
    for b in range(2):
        o = used[b]
        Sb = S[b][np.ix_(o, o)]
        assert e[b] @ e[b] == pytest.approx(y[b, o] @ np.linalg.solve(Sb, y[b, o]), rel=1e-12)
        assert logdet[b] == pytest.approx(np.linalg.slogdet(Sb)[1], rel=1e-12)
    buf = np.arange(5.0)[None, :, None]          # slots 0..4, newest written in slot 1
    assert chronological(buf, 1)[0, :, 0].tolist() == [2.0, 3.0, 4.0, 0.0, 1.0]


def test_monitor_window_sums_equal_the_statistic_of_the_window():
    """The monitor's running lag sums (the sample entering and the one leaving) give the Ljung-Box statistic of the
    last ``whiteness_window`` innovations in time order, also after a restart of one run."""
    B, nz, Ww = 3, 2, 40
    hm = HealthMonitor(B, nz, 1, window=10, whiteness_window=Ww, whiteness_lags=5)
    rng = np.random.default_rng(4)
    hist = [[] for _ in range(B)]
    for t in range(130):
        if t == 70:
            hm.reset(np.array([False, True, False]), np.zeros((B, 1)), np.ones((B, 1)))
            hist[1] = []
        e = rng.standard_normal((B, nz)) + 0.5 * np.sin(0.3 * t)
        h = hm.update(np.ones(B), np.full(B, nz), np.ones(B, bool), 0, np.zeros(B, bool), np.zeros((B, 1)), 0,
                      t * 0.01, None, None, np.full(B, np.nan), e, np.zeros(B))
        for b in range(B):
            hist[b].append(e[b])
        for b in range(B):
            if len(hist[b]) >= Ww:
                ref = ljung_box(np.array(hist[b][-Ww:])[None], 5).max()
                assert h.whiteness[b] == pytest.approx(ref, rel=1e-9)
            else:
                assert np.isnan(h.whiteness[b])


def test_monitor_flags_correlated_innovations_only_once_the_window_is_full():
    hm = HealthMonitor(1, 2, 1, window=100)
    rng = np.random.default_rng(3)
    x = 0.0
    for t in range(150):
        x = 0.8 * x + rng.standard_normal()
        white = np.array([[rng.standard_normal(), x]])
        h = hm.update(np.array([1.0]), np.array([2]), np.array([True]), 0, np.array([False]), np.zeros((1, 1)), 0,
                      t * 0.01, None, None, np.array([np.nan]), white, np.array([-1.0]))
        if t < 99:
            assert not h.correlated[0] and np.isnan(h.whiteness[0])
    assert h.correlated[0] and not h.ok[0] and "not white" in " ".join(h.reasons(0))
    assert h.whiteness_high[0] == pytest.approx(chi2.isf(1e-3 / 2, 10))     # Bonferroni over the 2 channels
    assert h.log_likelihood[0] == pytest.approx(-150.0)


def _drive(N, seed, **plant):
    prof = make_profile("multisine", "four-wheel", duration=60.0, seed=seed)
    sim = runs.simulate("four-wheel", prof, None, seeds=N, seed=1000 + seed, duration=60.0,
                        param_ranges=dict(PASSENGER_CAR_RANGES), **plant)
    names = ("m", "Cx", "Cy")
    truth = {n: np.broadcast_to(np.asarray(sim.params[n], float), (N,)) for n in names}
    return sim, prior_draw(truth, names, 0.3, seed)


@pytest.mark.parametrize("name", ["dukf", "jukf"])
def test_whiteness_false_alarms_on_healthy_runs_and_a_delayed_input_is_flagged(name):
    """Healthy runs (model = plant, held-out vehicles, 60 s multisine drives, prior 30 % off): the whiteness flag at
    the end is raised in at most the binomial bound of a 1 % rate (alpha = 1e-3) of the runs. The negative control:
    the same drives with the inputs logged 30 ms late are flagged in at least 90 % of the runs (with a 1 s window
    instead of the default 10 s, a third of them were)."""
    N = 48
    sim, init = _drive(N, seed=21)
    h = runs.estimate(sim, name, init=init, seed=0).final.health
    assert int(h.correlated.sum()) <= binom.isf(1e-3, N, 0.01), h.whiteness
    late, init = _drive(N, seed=21, input_delay=0.03)
    assert late.u_measured is not None        # the estimator gets the inputs as logged, not as applied
    hl = runs.estimate(late, name, init=init, seed=0).final.health
    assert hl.correlated.mean() >= 0.9, hl.whiteness


def test_a_window_emptied_by_a_run_that_ended_is_no_evidence():
    """A run whose observations stop (a drive that ended early: every channel missing) leaves a whiteness window of
    zeros: the running lag sums keep only their rounding residue, whose ratios once made ``Q`` 1e2-1e6 and flagged
    the run. Now ``Q`` of that window is 0, as :func:`ljung_box` of zeros; the negative control: while the
    correlated innovations are still in the window the run stays flagged."""
    Ww = 200
    hm = HealthMonitor(1, 1, 1, window=50, whiteness_window=Ww, whiteness_lags=10)
    rng = np.random.default_rng(8)
    x = 0.0
    flagged_while_in = []
    for t in range(3 * Ww):
        x = 0.9 * x + 3.0 * rng.standard_normal()
        e = np.array([[x if t < Ww + 50 else 0.0]])         # correlated, then nothing observed
        h = hm.update(np.ones(1), np.ones(1, dtype=int), np.ones(1, bool), 0, np.zeros(1, bool), np.zeros((1, 1)), 0,
                      t * 0.01, None, None, np.array([np.nan]), e, np.zeros(1))
        if Ww <= t < Ww + 100:
            flagged_while_in.append(bool(h.correlated[0]))
    assert all(flagged_while_in)
    assert h.whiteness[0] == 0.0 and not h.correlated[0]
    # the cause: the lag sums of the window of zeros are rounding residue, and the old rule (judge where c0 > 0)
    # read a correlation into it
    c = hm._white_c[0, :, 0]
    assert 0 < abs(c[0]) < 1e-9
    k = np.arange(1, 11)
    assert Ww * (Ww + 2) * (c[1:] ** 2 / (Ww - k)).sum() / c[0] ** 2 > h.whiteness_high[0]
    assert ljung_box(np.zeros((1, Ww, 1)), 10)[0, 0] == 0.0
