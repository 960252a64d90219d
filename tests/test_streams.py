"""Per-run random streams: each row's numbers are exactly its own generator's, whatever the batching."""

import numpy as np
import pytest

from vehicle_env.streams import RowStreams, child_generators, row_seeds


def _direct(seed, n_norm, n_unif):
    g_norm, g_unif = child_generators(np.random.default_rng(seed))
    return g_norm.standard_normal(n_norm), g_unif.random(n_unif)


def test_rows_see_their_own_generator_whatever_the_request_pattern():
    """Row i of a batch seeded 10 gets exactly the numbers of default_rng(10 + i)'s children, across
    refills (block 16 forces many), uneven request sizes and requests for a subset of rows."""
    s = RowStreams.from_seeds(10, 3, block=16)
    got_n = [[], [], []]
    got_u = [[], [], []]
    pattern = [(5, None), (7, [True, False, True]), (40, None), (1, [False, True, False]), (13, None),
               (9, [True, True, True])]
    for n, rows in pattern:
        mask = np.ones(3, bool) if rows is None else np.array(rows)
        a = s.normal(n, rows)
        b = s.uniform(n + 1, rows)
        for i in range(3):
            if mask[i]:
                got_n[i].append(a[i])
                got_u[i].append(b[i])
            else:
                assert np.all(a[i] == 0) and np.all(b[i] == 0)
    for i in range(3):
        gn, gu = np.concatenate(got_n[i]), np.concatenate(got_u[i])
        dn, du = _direct(10 + i, gn.size, gu.size)
        np.testing.assert_array_equal(gn, dn)
        np.testing.assert_array_equal(gu, du)


def test_batch_equals_single_runs():
    batch = RowStreams.from_seeds(3, 4)
    singles = [RowStreams.from_seeds(3 + i, 1) for i in range(4)]
    for n in (3, 500, 2000, 1):
        a = batch.normal(n)
        for i, s in enumerate(singles):
            np.testing.assert_array_equal(a[i], s.normal(n)[0])


def test_reseed_restarts_only_the_chosen_rows():
    s = RowStreams.from_seeds(0, 2)
    first = s.normal(4)
    s.reseed(np.array([False, True]), [np.random.default_rng(1)])
    again = s.normal(4)
    np.testing.assert_array_equal(again[1], first[1])                 # row 1 restarted on seed 1
    assert not np.array_equal(again[0], first[0])                     # row 0 went on


@pytest.mark.parametrize("bad, match", [(-1, "non-negative"), ([1, 2], "one seed per run"), ("x", "integer"),
                                        ([1, -2, 3], "non-negative"), (1.5, "integer")])
def test_bad_seeds_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        row_seeds(bad, 3, "seed")


def test_row_seeds():
    assert row_seeds(5, 3) == [5, 6, 7]
    assert row_seeds([9, 1], 2) == [9, 1]
    assert row_seeds(None, 2) == [None, None]
    assert row_seeds([3, None], 2) == [3, None]                  # SyncVectorEnv's per-row form
