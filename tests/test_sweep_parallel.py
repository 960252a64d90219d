"""The sweep's choice of processes or threads (the default ``--workers``), the record of it, and the scaling
figures of ``bench`` (their arithmetic, on made-up timings: no wall clock here)."""

from __future__ import annotations

import json
import os

import pytest

from estimators.apps.bench.sweeps import _scaling
from estimators.apps.sweep import parse_spec, run_sweep
from estimators.apps.sweep.parallel import _batches, across_runs_min_batch, choose, numba_threads
from estimators.apps.sweep.plan import plan_tasks

SMALL = {"name": "p", "model": "kinematic", "estimators": ["dukf"], "profiles": ["sine-steer"], "duration": 1.0,
         "seeds": 3, "vehicle_ranges": {"count": 2, "lf": [1.0, 2.0], "lr": [1.0, 2.0]}}


@pytest.mark.parametrize("count, seeds, profiles, bs, workers", [
    (16, 8, 1, 256, 2), (16, 8, 2, 256, 2), (5, 3, 1, 4, 2), (7, 1, 2, 3, 3), (1, 1, 1, 256, 2), (40, 25, 1, 256, 4)])
def test_batches_are_the_ones_plan_tasks_cuts(count, seeds, profiles, bs, workers):
    """The sizes the choice reasons about are those of the planner's tasks."""
    spec = parse_spec(dict(SMALL, seeds=seeds, profiles=["sine-steer", "multisine"][:profiles],
                           vehicle_ranges=dict(SMALL["vehicle_ranges"], count=count)))
    groups = [spec.run_count // profiles] * profiles
    planned = sorted(t.size for t in plan_tasks(spec, batch_size=bs, workers=workers))
    assert sorted(_batches(groups, bs, workers)) == planned


def test_one_core_or_one_batch_runs_in_this_process():
    p = choose([256], 1, 256, 8)
    assert (p.mode, p.workers, p.threads) == ("threads", 1, 1) and "one core" in p.reason
    p = choose([1], 2, 256, 8)
    assert (p.mode, p.workers, p.threads) == ("threads", 1, 2) and "1 run" in p.reason


def test_processes_when_every_worker_gets_a_batch():
    p = choose([256], 2, 256, 8)
    assert (p.mode, p.workers, p.threads) == ("processes", 2, 1)
    assert "2 batches of 128-128 runs" in p.reason
    p = choose([1000, 1000], 4, 256, 8)          # 8 batches of 250: four workers
    assert (p.mode, p.workers) == ("processes", 4)
    assert choose([3], 8, 256, None).workers == 3  # no more workers than batches
    assert choose([10], 2, 256, None).mode == "processes"    # no kernel across runs to keep


def test_threads_when_processes_would_cut_below_the_kernel_across_runs():
    p = choose([12], 2, 256, 8)        # 2 x 6 runs < 8 <= 12
    assert (p.mode, p.threads) == ("threads", 2) and "below the 8" in p.reason
    assert choose([16], 2, 256, 8).mode == "processes"     # 2 x 8: each still gets the kernel across runs
    assert choose([6], 2, 256, 8).mode == "processes"      # one process would not get it either


def test_the_minimum_batch_comes_from_the_estimators(monkeypatch):
    from estimators.core.registry import get

    dukf = get("dukf")
    assert across_runs_min_batch(["dukf"]) == dukf._soa_min_batch
    assert across_runs_min_batch(["pf-ukf"]) is None            # no kernel across runs
    assert across_runs_min_batch(["dukf", "jukf"]) == max(dukf._soa_min_batch, get("jukf")._soa_min_batch)
    monkeypatch.setenv("VEHICLE_ESTIMATION_NUMBA", "0")         # the numpy reference: no kernel at all
    assert across_runs_min_batch(["dukf"]) is None


def test_the_line_says_what_runs_where():
    assert choose([256], 2, 256, 8).line().startswith("2 worker processes, one compiled-kernel thread each (chosen:")
    assert choose([1], 2, 256, 8).line().startswith("1 process (this one), compiled kernels on 2 threads (chosen:")


def test_default_workers_are_printed_and_kept_in_sweep_json(tmp_path, capsys):
    spec = parse_spec(SMALL)          # 6 runs, dukf: 2 x 3 < 8, 6 < 8 -> processes
    res = run_sweep(spec, tmp_path / "o", stream=None)
    assert res.failed == 0
    err = capsys.readouterr().err
    expected = choose([spec.run_count], os.cpu_count() or 1, spec.batch_size, across_runs_min_batch(["dukf"]))
    assert expected.line() in err
    meta = json.loads((tmp_path / "o" / "sweep.json").read_text())
    assert meta["parallelism"] == expected.as_dict() and meta["workers"] == expected.workers
    run_sweep(spec, tmp_path / "w1", workers=1, quiet=True)
    meta = json.loads((tmp_path / "w1" / "sweep.json").read_text())
    assert meta["parallelism"]["mode"] == "threads" and meta["parallelism"]["chosen"] is False


def test_numba_threads_is_restored():
    numba = pytest.importorskip("numba")
    before = numba.get_num_threads()
    with numba_threads(1):
        assert numba.get_num_threads() == 1
    assert numba.get_num_threads() == before
    with numba_threads(None):
        assert numba.get_num_threads() == before


def _fake_timed(walls):
    """A ``timed`` that returns the next (wall, cpu) of ``walls[label kind]`` and records the keywords."""
    calls = []

    def timed(label, **kw):
        kind = "one" if kw.get("threads") == 1 else "threads" if kw.get("threads") else "many"
        calls.append((kind, kw))
        return walls[kind].pop(0)
    return timed, calls


def test_scaling_efficiency_is_throughput_n_over_n_throughput_1():
    timed, calls = _fake_timed({"one": [(10.0, 10.0), (12.0, 10.0), (10.0, 10.0)],
                                "many": [(5.5, 11.0), (6.0, 11.5), (6.25, 12.5)],
                                "threads": [(8.0, 10.0)] * 3})
    out = _scaling(timed, 256, 3, 2)
    assert [k for k, _ in calls] == ["one", "many", "threads"] * 3          # interleaved
    assert all(kw == {"workers": 2} for k, kw in calls if k == "many")        # N processes, one thread each
    assert all(kw == {"workers": 1, "threads": 1} for k, kw in calls if k == "one")
    effs = [10 / 11, 12 / 12, 10 / 12.5]
    assert out["sweep_parallel_efficiency"] == pytest.approx(sorted(effs)[1])
    assert (out["sweep_parallel_efficiency_min"], out["sweep_parallel_efficiency_max"]) == \
        pytest.approx((min(effs), max(effs)))
    assert out["sweep_throughput_1_runs_s"] == pytest.approx(256 / 10.0)
    assert out["sweep_throughput_n_runs_s"] == pytest.approx(256 / 6.0)
    assert out["sweep_parallel_efficiency_cpu"] == pytest.approx(10 / 11.5)
    # negative control: N workers no faster than one -> efficiency 1/N, far below the target
    timed, _ = _fake_timed({"one": [(10.0, 10.0)], "many": [(10.0, 20.0)], "threads": [(10.0, 10.0)]})
    assert _scaling(timed, 256, 1, 2)["sweep_parallel_efficiency"] == pytest.approx(0.5)


# ----------------------------------------------------------------- a forked worker's first compile (cold cache)
def _compile_something() -> int:
    """What a forked worker does on a cold kernel cache: compile (numba re-reads its NUMBA_* variables then)."""
    import numba       # test-only: the module's other tests need no numba

    return int(numba.njit(lambda x: x + 1)(1))


def _numba_mask_only() -> None:
    """The negative control: the one thread set without making the environment agree with the pool."""
    import numba

    numba.set_num_threads(1)


@pytest.mark.skipif(not hasattr(os, "fork"), reason="forked workers need os.fork")
@pytest.mark.parametrize("initializer, works", [("sweep", True), ("mask only", False)])
def test_a_forked_worker_compiles_after_the_sweeps_thread_setting(monkeypatch, initializer, works):
    """A sweep sets NUMBA_NUM_THREADS=1 for its workers; a forked one keeps the parent's pool size, and numba
    refuses a compile whose environment disagrees with a launched pool (every run of a sweep on a cold cache
    failed so). The sweep's worker set-up compiles; the control (only the thread mask) raises numba's error."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    import numba

    from estimators.apps.sweep.execute import _init_worker

    other = "1" if numba.config.NUMBA_NUM_THREADS != 1 else "2"
    monkeypatch.setenv("NUMBA_NUM_THREADS", other)           # what the sweep's parent sets, unlike its pool size
    init = _init_worker if initializer == "sweep" else _numba_mask_only
    with ProcessPoolExecutor(1, mp_context=mp.get_context("fork"), initializer=init) as pool:
        fut = pool.submit(_compile_something)
        if works:
            assert fut.result(timeout=300) == 2
        else:
            with pytest.raises(RuntimeError, match="NUMBA_NUM_THREADS"):
                fut.result(timeout=300)
