"""Our batched Dual UKF against the hand-written filterpy baseline of the benchmark.

Two interlinked ``filterpy.kalman.UnscentedKalmanFilter`` objects (state and
log-parameters) are the textbook dual UKF of Algorithm 2; with the same options
(no recurrent sensitivity, the sensor noise in the parameter innovation, no
random-walk decay) our ``dukf`` must produce the same numbers, run by run, also
when several different runs go through it as one batch.
"""

import numpy as np
import pytest

import estimators
from estimators.apps.bench.baseline import FilterpyDualUKF
from estimators.apps.bench.data import synthetic_four_wheel_data
from estimators.apps.experiments.paper import PAPER_GUESS
from vehicle_env.defaults import INITIAL_STATE
from vehicle_env.params import DEFAULT_PARAMS


@pytest.mark.parametrize("name, kw", [("dukf", dict(recurrent=False, param_innovation="measurement")),
                                      ("dukf-paper", {})])
@pytest.mark.parametrize("batch", [1, 3])
def test_dukf_equals_two_interlinked_filterpy_ukfs(batch, name, kw):
    """``dukf`` with the paper's options, and the registered ``dukf-paper``, are the filterpy baseline."""
    steps = 150
    model, us, zs = synthetic_four_wheel_data(steps, batch, seed=4)
    ours = estimators.make(name, model="four-wheel", batch_size=batch, param_noise_decay=1.0, param_noise=3e-4,
                           **kw)
    ours.reset(theta0=PAPER_GUESS)
    phi0, Pphi0 = ours.prior(PAPER_GUESS)
    bases = [FilterpyDualUKF(model, ours.param_names, DEFAULT_PARAMS.theta(model.param_names),
                             x0=INITIAL_STATE["four-wheel"], P0=np.eye(3), phi0=phi0[0], Pphi0=Pphi0[0],
                             Q=ours.Q[0], R=ours.R[0], Qphi=np.diag(ours.param_noise[0] ** 2))
             for _ in range(batch)]
    for k in range(steps):
        e = ours.step(us[k], zs[k])
        for b, base in enumerate(bases):
            x, theta = base.step(us[k, b], zs[k, b])
            # 1e-9 relative: the same floating-point algorithm in a different summation order
            np.testing.assert_allclose(e.x[b], x, rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(e.theta[b], theta[ours._est_idx], rtol=1e-9)
    # and it actually moved the parameters from the initial guess
    assert np.all(np.abs(e.theta[0] / np.array(list(PAPER_GUESS.values())) - 1) > 1e-3)
