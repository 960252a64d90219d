"""The latent input's walk measured from the logged inputs (:func:`estimators.filters.latent.input_walk_from`).

Facts from outside its code: a simulated integrated random walk of known walk ``q`` seen with white noise ``s``
(the latent model itself: its maximum-likelihood walk must be ``q`` within a step or two of the grid), pure noise
(no input at all: the smallest walk of the grid), and a steering chirp whose frequency rises over the drive (the
walk must follow its fastest stretch: a sine's second difference per step ``A (2 pi f dt)^2``)."""

import numpy as np

from estimators.filters.latent import WALK_GRID, input_walk_from

STEP = WALK_GRID[1] / WALK_GRID[0]


def _irw(T, B, q, s, seed):
    rng = np.random.default_rng(seed)
    du = np.cumsum(q * rng.standard_normal((T, B)), axis=0)
    return np.cumsum(du, axis=0) + s * rng.standard_normal((T, B))


def test_walk_of_a_simulated_latent_input_is_its_own():
    s = 0.002
    for q in (0.05 * s, 0.5 * s):
        got = input_walk_from(_irw(4000, 6, q, s, seed=int(q * 1e6))[..., None], s)[:, 0]
        # the largest of 4 windowed estimates: a little above q, within three grid steps
        assert (got >= q / STEP).all() and (got <= q * STEP**3).all(), (q, got)


def test_pure_noise_gets_the_smallest_walk_and_a_chirp_its_fastest_stretch():
    s, dt = float(np.radians(0.1)), 0.01
    rng = np.random.default_rng(2)
    t = np.arange(4000) * dt
    noise = s * rng.standard_normal((4000, 3, 1))
    assert np.allclose(input_walk_from(noise, s), WALK_GRID[0] * s)
    f = 0.05 + (1.0 - 0.05) * t / t[-1] / 2          # instantaneous frequency of sin(2 pi (f0 t + (f1-f0) t^2 / 2T))
    delta = 0.05 * np.sin(2 * np.pi * f * t)
    u = (delta[:, None] + s * rng.standard_normal((4000, 3)))[..., None]
    fast, slow = input_walk_from(u, s)[:, 0], input_walk_from(u[:1000], s)[:, 0]
    assert (fast > 3 * slow).all(), (fast, slow)
    # the second-difference estimate this replaces: pure noise at 100 Hz (6 s^2 against the chirp's < 1 %)
    d2 = np.diff(u[..., 0], n=2, axis=0)
    assert abs(d2.var(axis=0) / (6 * s * s) - 1).max() < 0.1
