"""Bad inputs, every class: refused in one line before any work or output, from the CLI and from the API.

The contract (docs, "Command line"): a command given a bad value exits with status 2 and prints exactly ONE line
on stderr naming the offender (option, spec key or file), no traceback, no warning, nothing on stdout, nothing
written; the work never starts (the functions that would do it are replaced by ones that fail the test). From
the API the same inputs raise a ``ValueError`` naming the argument. Classes: requests too big for this machine
(runs, steps, rows, samples, particles: memory), output paths that cannot be written, malformed files, values
that cannot be represented (priors, complex numbers), wrong types, and names the model does not have.
A few cases also run the real command in a subprocess (the installed entry point's behaviour).
"""

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

import vehicle_env  # noqa: F401  (registers the envs)
from estimators.apps.cli import main

GOOD_SPEC = 'model = "four-wheel"\nestimators = ["dukf"]\nprofiles = ["sine-steer"]\nduration = 1.0\n'


def _write_files(tmp: Path) -> None:
    """The bad (and a few good) files the cases name, all small."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    from estimators.analysis.logs import write_log
    from estimators.apps.sweep import load_spec
    from estimators.apps.sweep.driver import _normalised
    from estimators.apps.sweep.store import Store

    T = 20
    t = np.arange(T) * 0.01
    u = np.full((T, 5), 0.01)
    z = np.tile([20.0, 0.0, 0.0], (T, 1))
    names = ["s_FL", "s_FR", "s_RL", "s_RR", "delta"]
    write_log(tmp / "ok.csv", t, u, z)
    lines = (tmp / "ok.csv").read_text().splitlines()
    (tmp / "dup.csv").write_text("\n".join([lines[0] + ",vx"] + [ln + ",1" for ln in lines[1:]]) + "\n")
    (tmp / "text.csv").write_text(lines[0] + "\n" + lines[1].replace("20.0", "fast", 1) + "\n" + lines[2] + "\n")
    (tmp / "complexcell.csv").write_text(lines[0] + "\n" + lines[1].replace("20.0", "20+1j", 1) + "\n" + lines[2]
                                         + "\n")
    (tmp / "onerow.csv").write_text(lines[0] + "\n" + lines[1] + "\n")
    (tmp / "backwards.csv").write_text("\n".join([lines[0], lines[2], lines[1]] + lines[3:]) + "\n")
    (tmp / "empty.csv").write_text("")
    (tmp / "binary.csv").write_bytes(b"\x89\xff\xfe\x00garbage")
    (tmp / "nocol.csv").write_text("t,s_FL\n0,0.01\n0.01,0.01\n")
    t_gap = t.copy()
    t_gap[-1] = 1e6                                    # the gap filler would insert 1e8 rows
    write_log(tmp / "gap.csv", t_gap, u, z)
    cols = {"t": t, **{n: u[:, i] for i, n in enumerate(names)}, "vy": z[:, 1], "r": z[:, 2]}
    pq.write_table(pa.table({**cols, "vx": pa.array([[1.0, 2.0]] * T)}), tmp / "list.parquet")
    pq.write_table(pa.table({**cols, "vx": pa.array([{"a": 1.0}] * T)}), tmp / "struct.parquet")
    arrays = [pa.array(z[:, 0])] + [pa.array(v) for v in cols.values()] + [pa.array(z[:, 0])]
    pq.write_table(pa.Table.from_arrays(arrays, names=["vx"] + list(cols) + ["vx"]), tmp / "dup.parquet")
    (tmp / "garbage.parquet").write_bytes(b"PAR1 this is not parquet PAR1")
    np.savez(tmp / "complex.npz", **{**cols, "vx": z[:, 0] + 1j})
    (tmp / "garbage.npz").write_bytes(b"not a zip")
    (tmp / "log.txt").write_text("t,vx\n")
    (tmp / "a_file").write_text("keep me\n")
    (tmp / "a_dir").mkdir()
    (tmp / "fold.png").mkdir()
    # sweep specs
    (tmp / "good.toml").write_text(GOOD_SPEC)
    for name, extra in {
        "seeds": "seeds = 1000000000\n",
        "axes": "seeds = 1000\n[vary]\ninit_scale = [%s]\nprior_std = [%s]\n" % (
            ", ".join(f"{1 + i / 1e4:.6f}" for i in range(1000)),
            ", ".join(f"{0.1 + i / 1e5:.7f}" for i in range(1000))),
        "count": "[vehicle_ranges]\ncount = 1000000000\nm = [1000.0, 2000.0]\n",
        "init": "[init]\nm = 1e300\n",
        "scale": "[vary]\ninit_scale = [1e300]\n",
        "pstd": "[vary]\nprior_std = [1e200]\n",
        "known": '[known]\nCA = [1e300, 1e299]\n',
        "particles": '[estimator_options.dukf]\nnis_window = 1\n',
        "batch": "batch_size = 100000\nseeds = 100000\n",
    }.items():
        text = GOOD_SPEC + extra if name != "batch" else GOOD_SPEC.replace("duration = 1.0", "duration = 600.0") + extra
        (tmp / f"spec_{name}.toml").write_text(text)
    (tmp / "spec_duration.toml").write_text(GOOD_SPEC.replace("duration = 1.0", "duration = 1e9"))
    (tmp / "spec_pf.toml").write_text(GOOD_SPEC.replace('["dukf"]', '["pf-ukf"]')
                                      + "[estimator_options.pf-ukf]\nnum_particles = 1000000000\n")
    (tmp / "spec_kin.toml").write_text('model = "kinematic"\nestimators = ["dukf"]\nprofiles = ["sine-steer"]\n'
                                       "duration = 1.0\n[known]\nCA = 0.5\n")
    (tmp / "spec_bad.toml").write_text("model = [unclosed\n")
    (tmp / "spec_binary.toml").write_bytes(b"\xff\xfe\x00\x01")
    # sweep directories
    (tmp / "corrupt").mkdir()
    (tmp / "corrupt" / "sweep.json").write_text("{not json")
    (tmp / "notdict").mkdir()
    (tmp / "notdict" / "sweep.json").write_text("[]")
    spec = load_spec(tmp / "good.toml")
    for d, content in (("garbage_runs", b"PAR1 garbage"), ("nocols_runs", None)):
        store = Store(tmp / d)
        store.prepare()
        store.write_meta({"name": spec.name, "spec": _normalised(spec.to_dict()), "run_count": 1, "status": "running"})
        if content is None:
            pq.write_table(pa.table({"x": [1.0]}), store.runs_dir / "batch-0.parquet")
        else:
            (store.runs_dir / "batch-0.parquet").write_bytes(content)
        store.cleanup()
    (tmp / "nobatch").mkdir()
    (tmp / "nobatch" / "sweep.json").write_text(json.dumps({"spec": {}}))


def _tree(root: Path) -> dict:
    """Every file (size, modification time) and folder under ``root`` (a folder's own time changes when a file is
    created and removed in it, as the commands' writability probe does, leaving nothing behind)."""
    return {str(p.relative_to(root)): (p.stat().st_size, p.stat().st_mtime_ns) if p.is_file() else "dir"
            for p in root.rglob("*")}


def _forbid_work(monkeypatch) -> None:
    """Every entry point of real work fails the test: a refusal must come before any of them."""
    from estimators.analysis import logs
    from estimators.apps.bench import run as bench
    from estimators.apps.experiments import calibration, mismatch, reproduce
    from estimators.analysis import runs
    from estimators.apps.rl import cma_policy
    from estimators.apps.sweep import driver, report

    import vehicle_env.profiles as profiles

    def fail(*a, **k):
        pytest.fail("the work started before the arguments were checked")

    for mod, name in ((runs, "simulate"), (logs, "estimate_log"), (calibration, "calibrate"),
                      (mismatch, "run_mismatch"), (reproduce, "reproduce"), (bench, "run_bench"),
                      (driver, "execute"), (report, "summarize_rows"), (cma_policy, "train_cma"),
                      (profiles, "record_scenario")):
        monkeypatch.setattr(mod, name, fail)


#: (argv, what the one line must name); {tmp} is the test's folder
CLI = [
    # --- the whole parser: wrong types, unknown and missing options (argparse, one line)
    (["run", "--seed", "1.5"], "--seed"),
    (["run", "--seed", "1e3"], "--seed"),
    (["run", "--duration", "abc"], "--duration"),
    (["run", "--friction", "abc"], "--friction"),
    (["run", "--bogus"], "--bogus"),
    (["run", "--json", "extra"], "extra"),
    (["calibrate", "--runs", "abc"], "--runs"),
    (["calibrate", "--runs", "2.5"], "--runs"),
    (["calibrate", "--seed", "x"], "--seed"),
    (["calibrate", "--duration", "abc"], "--duration"),
    (["mismatch", "--seeds", "abc"], "--seeds"),
    (["mismatch", "--jobs", "1.5"], "--jobs"),
    (["reproduce", "--seeds", "abc"], "--seeds"),
    (["reproduce", "--jobs", "two"], "--jobs"),
    (["bench", "--batch", "abc"], "--batch"),
    (["bench", "--batch", "1.5"], "--batch"),
    (["rl-bench", "--episodes", "abc"], "--episodes"),
    (["rl-bench", "--budget", "abc"], "--budget"),
    (["profiles", "record", "roundabout-v0", "--seed", "abc", "--out", "{tmp}/r.npz"], "--seed"),
    (["profiles", "record", "roundabout-v0"], "--out"),
    (["estimate"], "--data"),
    (["estimate", "--data", "{tmp}/ok.csv", "--init-std", "abc"], "--init-std"),
    (["sweep"], "SPEC"),
    (["frobnicate"], "frobnicate"),
    # --- unbounded work: the size is estimated first and refused with the size and the limit
    (["run", "--duration", "1e9"], "--duration"),
    (["run", "--duration", "inf"], "--duration"),
    (["run", "--duration", "nan"], "--duration"),
    (["run", "--model", "kinematic", "--duration", "1e12"], "--duration"),
    (["run", "--model", "cascade", "--duration", "1e9"], "--duration"),
    (["estimate", "--data", "{tmp}/gap.csv"], "gap.csv"),
    (["calibrate", "--runs", "1000000000", "--out", "{tmp}/cal"], "--runs"),
    (["calibrate", "--runs", "100000000", "--estimators", "dukf", "--out", "{tmp}/cal"], "--runs"),
    (["calibrate", "--duration", "1e9", "--out", "{tmp}/cal"], "--duration"),
    (["mismatch", "--duration", "1e9", "--out", "{tmp}/mm"], "--duration"),
    (["mismatch", "--duration", "inf", "--out", "{tmp}/mm"], "--duration"),
    (["mismatch", "--seeds", "1000000000", "--out", "{tmp}/mm"], "--seeds"),
    (["reproduce", "--seeds", "1000000000", "--out", "{tmp}/rep"], "--seeds"),
    (["bench", "--batch", "1000000000000"], "--batch"),
    (["bench", "--batch", "100000000"], "--batch"),
    (["rl-bench", "--episodes", "1000000000"], "--episodes"),
    (["rl-bench", "--popsize", "1000000000"], "--popsize"),
    (["rl-bench", "--train-episodes", "1000000000"], "--train-episodes"),
    (["rl-bench", "--horizon", "1e9"], "--horizon"),
    (["rl-bench", "--train-horizon", "1e9"], "--train-horizon"),
    (["profiles", "record", "roundabout-v0", "--duration", "1e9", "--out", "{tmp}/r.npz"], "--duration"),
    (["profiles", "record", "roundabout-v0", "--duration", "inf", "--out", "{tmp}/r.npz"], "--duration"),
    (["profiles", "record", "roundabout-v0", "--frequency", "1000000000", "--out", "{tmp}/r.npz"], "--frequency"),
    (["profiles", "record", "roundabout-v0", "--model", "four-wheel", "--dt", "1e-12", "--out", "{tmp}/r.npz"],
     "--dt"),
    (["sweep", "{tmp}/spec_seeds.toml", "--out", "{tmp}/sw"], "seeds"),
    (["sweep", "{tmp}/spec_count.toml", "--out", "{tmp}/sw"], "vehicle_ranges.count"),
    (["sweep", "{tmp}/spec_axes.toml", "--out", "{tmp}/sw"], "runs"),
    (["sweep", "{tmp}/spec_duration.toml", "--out", "{tmp}/sw"], "duration"),
    (["sweep", "{tmp}/spec_pf.toml", "--out", "{tmp}/sw"], "num_particles"),
    (["sweep", "{tmp}/spec_batch.toml", "--out", "{tmp}/sw", "--workers", "1"], "batch"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/sw", "--batch-size", "0"], "--batch-size"),
    # --- output paths, checked before the work
    (["run", "--duration", "1", "--plot", "{tmp}/nodir/fig.png"], "--plot"),
    (["run", "--duration", "1", "--plot", "{tmp}/a_file/fig.png"], "--plot"),
    (["run", "--duration", "1", "--plot", "{tmp}/fold.png"], "--plot"),
    (["run", "--duration", "1", "--plot", "{tmp}/fig.jpg"], "--plot"),
    (["estimate", "--data", "{tmp}/ok.csv", "--out", "{tmp}/nodir/est.csv"], "--out"),
    (["estimate", "--data", "{tmp}/ok.csv", "--out", "{tmp}/a_dir"], "--out"),
    (["estimate", "--data", "{tmp}/ok.csv", "--out", "{tmp}/est.txt"], "--out"),
    (["estimate", "--data", "{tmp}/ok.csv", "--out", "{tmp}/ok.csv"], "--data"),
    (["estimate", "--data", "{tmp}/ok.csv", "--plot", "{tmp}/nodir/est.png"], "--plot"),
    (["estimate", "--data", "{tmp}/ok.csv", "--plot", "{tmp}/est.pdf"], "--plot"),
    (["estimate", "--data", "{tmp}/ok.csv", "--plot", "{tmp}/fold.png"], "--plot"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/a_file"], "--out"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/a_file/sub"], "--out"),
    (["mismatch", "--out", "{tmp}/a_file"], "--out"),
    (["mismatch", "--out", "{tmp}/a_file/sub"], "--out"),
    (["calibrate", "--out", "{tmp}/a_file"], "--out"),
    (["reproduce", "--out", "{tmp}/a_file"], "--out"),
    (["profiles", "record", "roundabout-v0", "--out", "{tmp}/nodir/r.npz"], "--out"),
    (["profiles", "record", "roundabout-v0", "--out", "{tmp}/r.txt"], "--out"),
    (["profiles", "record", "roundabout-v0", "--out", "{tmp}/a_dir"], "--out"),
    # --- malformed files: one line naming the file and what is wrong
    (["estimate", "--data", "{tmp}/dup.csv"], "dup.csv"),
    (["estimate", "--data", "{tmp}/list.parquet"], "list.parquet"),
    (["estimate", "--data", "{tmp}/struct.parquet"], "struct.parquet"),
    (["estimate", "--data", "{tmp}/dup.parquet"], "dup.parquet"),
    (["estimate", "--data", "{tmp}/garbage.parquet"], "garbage.parquet"),
    (["estimate", "--data", "{tmp}/complex.npz"], "complex.npz"),
    (["estimate", "--data", "{tmp}/garbage.npz"], "garbage.npz"),
    (["estimate", "--data", "{tmp}/text.csv"], "text.csv"),
    (["estimate", "--data", "{tmp}/complexcell.csv"], "complexcell.csv"),
    (["estimate", "--data", "{tmp}/onerow.csv"], "onerow.csv"),
    (["estimate", "--data", "{tmp}/backwards.csv"], "backwards.csv"),
    (["estimate", "--data", "{tmp}/empty.csv"], "empty.csv"),
    (["estimate", "--data", "{tmp}/binary.csv"], "binary.csv"),
    (["estimate", "--data", "{tmp}/nocol.csv"], "nocol.csv"),
    (["estimate", "--data", "{tmp}/missing.csv"], "missing.csv"),
    (["estimate", "--data", "{tmp}/log.txt"], "log.txt"),
    (["estimate", "--data", "{tmp}/a_dir"], "a_dir"),
    (["report", "{tmp}/corrupt"], "sweep.json"),
    (["report", "{tmp}/notdict"], "sweep.json"),
    (["report", "{tmp}/garbage_runs"], "batch-0.parquet"),
    (["report", "{tmp}/nocols_runs"], "batch-0.parquet"),
    (["report", "{tmp}/nobatch"], "nobatch"),
    (["report", "{tmp}/missing_dir"], "missing_dir"),
    (["report", "{tmp}/a_file"], "a_file"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/corrupt"], "sweep.json"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/corrupt", "--resume"], "sweep.json"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/notdict", "--resume"], "sweep.json"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/garbage_runs", "--resume"], "batch-0.parquet"),
    (["sweep", "{tmp}/spec_bad.toml", "--out", "{tmp}/sw"], "spec_bad.toml"),
    (["sweep", "{tmp}/spec_binary.toml", "--out", "{tmp}/sw"], "spec_binary.toml"),
    (["sweep", "{tmp}/missing.toml", "--out", "{tmp}/sw"], "missing.toml"),
    (["run", "--model", "kinematic", "--profile", "{tmp}/garbage.npz"], "garbage.npz"),
    (["run", "--model", "kinematic", "--profile", "{tmp}/binary.csv"], "binary.csv"),
    # --- values that cannot be represented; complex numbers
    (["run", "--init", "m=1e300"], "--init"),
    (["run", "--init", "m=1e-300"], "--init"),
    (["run", "--init", "Cx=1e200,m=1500"], "--init"),
    (["run", "--model", "kinematic", "--init", "lf=1e300"], "--init"),
    (["run", "--model", "cascade", "--duration", "1", "--init", "m=1e300"], "--init"),
    (["run", "--true", "m=1+2j"], "--true"),
    (["run", "--true", "m=inf"], "--true"),
    (["run", "--known", "CA=1e300+-1e299"], "--known"),
    (["run", "--known", "CA=0.5+-1e300"], "--known"),
    (["run", "--known", "CA=0.5+-0"], "--known"),
    (["run", "--known", "CA=1+1j"], "--known"),
    (["estimate", "--data", "{tmp}/ok.csv", "--init", "m=1e300"], "--init"),
    (["estimate", "--data", "{tmp}/ok.csv", "--init-std", "1e200"], "--init-std"),
    (["estimate", "--data", "{tmp}/ok.csv", "--init-std", "nan"], "--init-std"),
    (["estimate", "--data", "{tmp}/ok.csv", "--init-std", "-0.3"], "--init-std"),
    (["estimate", "--data", "{tmp}/ok.csv", "--known", "CA=1e300+-1e299"], "--known"),
    (["estimate", "--data", "{tmp}/ok.csv", "--measurement-noise", "1+2j"], "--measurement-noise"),
    (["estimate", "--data", "{tmp}/ok.csv", "--measurement-noise", "0"], "--measurement-noise"),
    (["estimate", "--data", "{tmp}/ok.csv", "--process-noise", "-1"], "--process-noise"),
    (["run", "--input-noise", "1j"], "--input-noise"),
    (["sweep", "{tmp}/spec_init.toml", "--out", "{tmp}/sw"], "init"),
    (["sweep", "{tmp}/spec_scale.toml", "--out", "{tmp}/sw"], "init_scale"),
    (["sweep", "{tmp}/spec_pstd.toml", "--out", "{tmp}/sw"], "prior_std"),
    (["sweep", "{tmp}/spec_known.toml", "--out", "{tmp}/sw"], "known"),
    (["sweep", "{tmp}/spec_particles.toml", "--out", "{tmp}/sw"], "nis_window"),
    # --- names the model does not have, values out of range
    (["run", "--model", "kinematic", "--known", "CA=0.5"], "--known"),
    (["run", "--model", "kinematic", "--known", "J=3000"], "--known"),
    (["run", "--known", "m=1500"], "--known"),
    (["run", "--known", "mass=1500"], "--known"),
    (["run", "--known", "CA"], "--known"),
    (["estimate", "--data", "{tmp}/ok.csv", "--model", "kinematic", "--known", "CA=0.5"], "--known"),
    (["estimate", "--data", "{tmp}/ok.csv", "--known", "m=1500"], "--known"),
    (["estimate", "--data", "{tmp}/ok.csv", "--estimate", "m,m"], "--estimate"),
    (["estimate", "--data", "{tmp}/ok.csv", "--estimate", "mass"], "--estimate"),
    (["estimate", "--data", "{tmp}/ok.csv", "--model", "boat"], "--model"),
    (["estimate", "--data", "{tmp}/ok.csv", "--sensor", "lidar"], "--sensor"),
    (["estimate", "--data", "{tmp}/ok.csv", "--estimator", "kalman9000"], "kalman9000"),
    (["sweep", "{tmp}/spec_kin.toml", "--out", "{tmp}/sw"], "known"),
    (["run", "--tyre", "slick"], "--tyre"),
    (["run", "--tyre", "magic-formula", "--friction", "-1"], "--friction"),
    (["run", "--input-noise", "-1"], "--input-noise"),
    (["run", "--input-noise", "0.1,0.1"], "--input-noise"),
    (["run", "--profile", "highway:nowhere-v0"], "nowhere-v0"),
    (["run", "--seed", "-5"], "--seed"),
    (["calibrate", "--runs", "1", "--out", "{tmp}/cal"], "--runs"),
    (["calibrate", "--duration", "0", "--out", "{tmp}/cal"], "--duration"),
    (["calibrate", "--model", "boat", "--out", "{tmp}/cal"], "--model"),
    (["calibrate", "--estimators", "dukf,dukf", "--out", "{tmp}/cal"], "--estimators"),
    (["calibrate", "--estimators", "zz", "--out", "{tmp}/cal"], "zz"),
    (["calibrate", "--seed", "-1", "--out", "{tmp}/cal"], "--seed"),
    (["mismatch", "--seeds", "0", "--out", "{tmp}/mm"], "--seeds"),
    (["mismatch", "--jobs", "0", "--out", "{tmp}/mm"], "--jobs"),
    (["mismatch", "--duration", "-1", "--out", "{tmp}/mm"], "--duration"),
    (["mismatch", "--estimators", "zz", "--out", "{tmp}/mm"], "zz"),
    (["reproduce", "--seeds", "0", "--out", "{tmp}/rep"], "--seeds"),
    (["reproduce", "--jobs", "0", "--out", "{tmp}/rep"], "--jobs"),
    (["reproduce", "--estimators", "zz", "--out", "{tmp}/rep"], "zz"),
    (["reproduce", "--four-wheel-profile", "zigzag", "--out", "{tmp}/rep"], "zigzag"),
    (["bench", "--batch", "0"], "--batch"),
    (["rl-bench", "--episodes", "0"], "--episodes"),
    (["rl-bench", "--budget", "1000"], "--budget"),
    (["rl-bench", "--budget", "nan"], "--budget"),
    (["rl-bench", "--horizon", "-1"], "--horizon"),
    (["rl-bench", "--policy", "zz"], "--policy"),
    (["rl-bench", "--objective", "zz"], "--objective"),
    (["rl-bench", "--seed", "-1"], "--seed"),
    (["rl-bench", "--popsize", "1"], "--popsize"),
    (["profiles", "record", "nowhere-v0", "--out", "{tmp}/r.npz"], "nowhere-v0"),
    (["profiles", "record", "roundabout-v0", "--model", "boat", "--out", "{tmp}/r.npz"], "--model"),
    (["profiles", "record", "roundabout-v0", "--duration", "-1", "--out", "{tmp}/r.npz"], "--duration"),
    (["profiles", "record", "roundabout-v0", "--frequency", "0", "--out", "{tmp}/r.npz"], "--frequency"),
    (["profiles", "record", "roundabout-v0", "--dt", "0", "--out", "{tmp}/r.npz"], "--dt"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/sw", "--workers", "abc"], "--workers"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/sw", "--executor", "dask"], "dask"),
    # --- found by probing every option with odd values (subnormal, infinite, shorter than one step)
    (["estimate", "--data", "{tmp}/ok.csv", "--init-std", "1e-320"], "--init-std"),
    (["estimate", "--data", "{tmp}/ok.csv", "--measurement-noise", "1e-320"], "measurement_noise"),
    (["estimate", "--data", "{tmp}/ok.csv", "--measurement-noise", "1e200"], "measurement_noise"),
    (["calibrate", "--duration", "1e-320", "--out", "{tmp}/cal"], "--duration"),
    (["mismatch", "--duration", "1e-320", "--out", "{tmp}/mm"], "--duration"),
    (["rl-bench", "--horizon", "1e-320"], "--horizon"),
    (["rl-bench", "--train-horizon", "0.001"], "--train-horizon"),
    (["profiles", "record", "roundabout-v0", "--duration", "1e-320", "--out", "{tmp}/r.npz"], "--duration"),
    (["profiles", "record", "roundabout-v0", "--dt", "inf", "--out", "{tmp}/r.npz"], "--dt"),
    (["profiles", "record", "roundabout-v0", "--seed", "-1", "--out", "{tmp}/r.npz"], "--seed"),
    # --- the commands' own cases (were in test_calibrate_cli, test_logs and test_sweep)
    (["calibrate", "--quiet", "--estimators", "nope"], "--estimators: unknown estimator nope"),
    (["calibrate", "--quiet", "--estimators", "dukf,dukf"], "twice"),
    (["calibrate", "--quiet", "--estimators", "dukf,"], "empty name"),
    (["calibrate", "--quiet", "--model", "tricycle"], "--model: unknown model"),
    (["calibrate", "--quiet", "--runs", "1"], "--runs must be >= 2"),
    (["calibrate", "--quiet", "--duration", "0"], "--duration"),
    (["calibrate", "--quiet", "--seed", "-3"], "--seed"),
    (["calibrate", "--quiet", "--out", "/proc/x/calibration"], "--out"),
    (["calibrate", "--quiet", "--markdown", "/proc/x/calibration.md"], "--markdown"),
    (["calibrate", "--quiet", "--markdown", "calibration.txt"], "--markdown"),
    (["estimate", "--data", "{tmp}/ok.csv", "--data", "nope.csv"], "nope.csv"),
    (["estimate", "--data", "{tmp}/ok.csv", "--model", "boat"], "boat"),
    (["estimate", "--data", "{tmp}/ok.csv", "--sensor", "lidar"], "lidar"),
    (["estimate", "--data", "{tmp}/ok.csv", "--estimate", "m,Jz"], "Jz"),
    (["estimate", "--data", "{tmp}/ok.csv", "--known", "CA=0.5+-x"], "CA"),
    (["estimate", "--data", "{tmp}/ok.csv", "--init", "lf=1.2"], "lf"),
    (["estimate", "--data", "{tmp}/ok.csv", "--out", "x.txt"], "--out"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/o", "--workers", "0"], "--workers"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/o", "--workers", "two"], "--workers"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/o", "--batch-size", "0"], "--batch-size"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/o", "--executor", "dask"], "dask"),
    (["sweep", "{tmp}/good.toml", "--out", "{tmp}/o", "--ray-address", "auto"], "--ray-address"),
]


@pytest.fixture
def tmp_files(tmp_path):
    _write_files(tmp_path)
    return tmp_path


@pytest.mark.parametrize("argv, offender", CLI, ids=[" ".join(a)[:60] for a, _ in CLI])
def test_cli_refuses_in_one_line_before_any_work(tmp_files, capsys, monkeypatch, argv, offender):
    argv = [a.replace("{tmp}", str(tmp_files)) for a in argv]
    _forbid_work(monkeypatch)
    monkeypatch.chdir(tmp_files)                         # default output folders would land here
    before = _tree(tmp_files)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        assert main(argv) == 2
    assert [str(w.message) for w in caught] == []        # no warning leaks
    cap = capsys.readouterr()
    lines = cap.err.strip().splitlines()
    assert len(lines) == 1, cap.err
    assert offender in lines[0] and "Traceback" not in cap.err and "error" in lines[0]
    assert cap.out == ""
    assert _tree(tmp_files) == before                    # nothing written, nothing created


SUBPROCESS = [
    (["run", "--seed", "1.5"], "--seed"),
    (["calibrate", "--runs", "abc"], "--runs"),
    (["estimate", "--data", "{tmp}/dup.csv"], "dup.csv"),
    (["sweep", "{tmp}/spec_seeds.toml", "--out", "{tmp}/sw"], "seeds"),
    (["bench", "--batch", "1000000000000"], "--batch"),
    (["report", "{tmp}/garbage_runs"], "batch-0.parquet"),
]


@pytest.mark.parametrize("argv, offender", SUBPROCESS, ids=[" ".join(a)[:40] for a, _ in SUBPROCESS])
def test_the_installed_command_refuses_in_one_line(tmp_files, argv, offender):
    argv = [a.replace("{tmp}", str(tmp_files)) for a in argv]
    before = _tree(tmp_files)
    r = subprocess.run([sys.executable, "-m", "estimators.apps.cli", *argv], capture_output=True, text=True,
                       cwd=tmp_files, env={**os.environ, "PYTHONWARNINGS": "always"}, timeout=300)
    assert r.returncode == 2 and r.stdout == ""
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and offender in lines[0] and "Traceback" not in r.stderr, r.stderr
    assert _tree(tmp_files) == before


# ------------------------------------------------------------------------------------------ the API
def _est(name="dukf", **kw):
    import estimators

    return estimators.make(name, backend="numpy", **kw)


def _reset(**kw):
    return _est().reset(**kw)


def _step(u, z):
    est = _est()
    est.reset()
    return est.step(u, z)


def _filter(u, z):
    est = _est()
    est.reset()
    return est.filter(u, z)


def _env(**kw):
    import gymnasium as gym

    env = gym.make("FourWheelVehicle-v0", **kw)
    env.reset(seed=0)
    return env


def _log(tmp, name):
    from estimators.analysis.logs import read_log

    _write_files(tmp)
    return read_log(tmp / name)


U, Z = [0.01, 0.01, 0.0, 0.0, 0.01], [20.0, 0.0, 0.0]

#: (call, the argument the ValueError names); each call gets the test's tmp folder
API = [
    (lambda t: _est(batch_size=10**12), "batch_size"),
    (lambda t: _est(batch_size=10**7), "batch_size"),
    (lambda t: _est("pf-ukf", num_particles=10**9), "num_particles"),
    (lambda t: _est("pf-ukf", batch_size=10**6), "batch_size"),
    (lambda t: _est(batch_size=1.5), "batch_size"),
    (lambda t: _est("pf-ukf", num_particles=2.5), "num_particles"),
    (lambda t: _reset(theta0={"m": 1e300}), "theta0"),
    (lambda t: _reset(theta0={"m": 1e-300}), "theta0"),
    (lambda t: _reset(theta0=[1500.0, 1e200, 4e4]), "theta0"),
    (lambda t: _reset(theta_std0=1e200), "theta_std0"),
    (lambda t: _reset(theta_std0={"Cy": 1e160}), "theta_std0"),
    (lambda t: _reset(x_std0=1e200), "x_std0"),
    (lambda t: _reset(theta_std0=1e-320), "theta_std0"),
    (lambda t: _est(nis_window=10**9), "nis_window"),
    (lambda t: _est(nis_window="a"), "nis_window"),
    (lambda t: _est(nis_window=float("nan")), "nis_window"),
    (lambda t: _est(measurement_noise=1e-320), "measurement_noise"),
    (lambda t: _est(measurement_noise=1e200), "measurement_noise"),
    (lambda t: _est(process_noise=1e200), "process_noise"),
    (lambda t: __import__("vehicle_env.profiles", fromlist=["x"]).make_profile("multisine", "four-wheel",
                                                                              dt=1e-12), "dt"),
    (lambda t: _reset(x0=[1e6, 0.0, 0.0]), "x0"),
    (lambda t: _reset(x0=[20.0, 0.0, 1e4]), "x0"),
    (lambda t: _est(known={"CA": (1e300, 1e299)}).reset(), "known"),
    (lambda t: _reset(theta0={"m": 1500 + 1j}), "theta0"),
    (lambda t: _reset(theta0=np.array([1500, 1.5e5, 4e4], complex)), "theta0"),
    (lambda t: _reset(x0=[20j, 0.0, 0.0]), "x0"),
    (lambda t: _reset(P0=np.eye(3) * (1 + 0j)), "P0"),
    (lambda t: _est(measurement_noise=[0.1j, 0.1, 0.01]), "measurement_noise"),
    (lambda t: _est(process_noise=1e-3 + 0j), "process_noise"),
    (lambda t: _est(known={"CA": 0.5 + 0.1j}), "known"),
    (lambda t: _est(known={"CA": (0.5 + 0j, 0.05)}), "known"),
    (lambda t: _est(known={"J": 3000j}), "known"),
    (lambda t: _step(np.array(U, complex), Z), "u"),
    (lambda t: _step(U, [20 + 1j, 0.0, 0.0]), "z"),
    (lambda t: _step(U, np.array(Z, np.complex64)), "z"),
    (lambda t: _step([0.01, 0.01, 0.0, 0.0, np.complex128(0.01)], Z), "u"),
    (lambda t: _step(U, [20.0, 0.0]), "z"),
    (lambda t: _step(["a"] * 5, Z), "u"),
    (lambda t: _filter(np.zeros((3, 5), complex), np.zeros((3, 3))), "u"),
    (lambda t: _filter(np.zeros((3, 5)), np.zeros((3, 3)) + 1j), "z"),
    (lambda t: _env().step(np.array([0, 0, 0, 0, 1j])), "action"),
    (lambda t: _env().step([0.0, 0.0, 0.0, 0.0, 1 + 0j]), "action"),
    (lambda t: _env().reset(options={"initial_state": ["a", "b", "c"]}), "initial_state"),
    (lambda t: _env().reset(options={"initial_state": [20 + 1j, 0.0, 0.0]}), "initial_state"),
    (lambda t: _env().reset(options={"initial_state": [20.0, 0.0]}), "initial_state"),
    (lambda t: _env(params={"m": 1500 + 1j}), "'m'"),
    (lambda t: _env(params={"m": np.complex128(1500)}), "'m'"),
    (lambda t: _env(measurement_noise=0.1j), "measurement_noise"),
    (lambda t: _env(process_noise=[1j, 0.0, 0.0]), "process_noise"),
    (lambda t: _env(param_ranges={"m": (1000j, 2000)}), "param_ranges"),
    (lambda t: _env(tyre="magic-formula", friction=1 + 1j), "friction"),
    (lambda t: _env(initial_state=[20j, 0.0, 0.0]), "initial_state"),
    (lambda t: __import__("gymnasium").make_vec("FourWheelVehicle-v0", num_envs=10**9,
                                                vectorization_mode="vector_entry_point"), "num_envs"),
    (lambda t: __import__("vehicle_env.profiles", fromlist=["x"]).make_profile("sine-steer", "four-wheel",
                                                                              duration=1e9), "duration"),
    (lambda t: __import__("vehicle_env.profiles", fromlist=["x"]).make_profile("multisine", "kinematic",
                                                                              duration=float("inf")), "duration"),
    (lambda t: __import__("vehicle_env.profiles", fromlist=["x"]).Profile(
        "p", "kinematic", np.ones((3, 2), complex), 0.1, [0.0, 0.0, 0.0, 10.0]), "u"),
    (lambda t: _log(t, "dup.csv"), "dup.csv"),
    (lambda t: _log(t, "list.parquet"), "list.parquet"),
    (lambda t: _log(t, "complex.npz"), "complex.npz"),
    (lambda t: _log(t, "gap.csv"), "gap.csv"),
    (lambda t: __import__("estimators.apps.sweep", fromlist=["x"]).parse_spec(
        {"model": "four-wheel", "estimators": ["dukf"], "profiles": ["sine-steer"], "seeds": 10**9}), "seeds"),
    (lambda t: __import__("estimators.apps.sweep", fromlist=["x"]).parse_spec(
        {"model": "kinematic", "estimators": ["dukf"], "profiles": ["sine-steer"], "known": {"CA": 0.5}}), "known"),
    (lambda t: (_write_files(t), __import__("estimators.apps.sweep.store", fromlist=["x"]).Store(t / "corrupt")
                .read_meta()), "sweep.json"),
    (lambda t: (_write_files(t), __import__("estimators.apps.sweep.report", fromlist=["x"]).load_rows(
        t / "garbage_runs")), "batch-0.parquet"),
    (lambda t: __import__("estimators.core.known", fromlist=["x"]).parse_known("CA=1e300+-1e299"), "CA"),
    (lambda t: __import__("estimators.core.limits", fromlist=["x"]).check_output_file(t / "nodir" / "x.csv", "out"),
     "out"),
]


@pytest.mark.parametrize("call, offender", API, ids=[f"api{i}" for i in range(len(API))])
def test_api_raises_value_error_naming_the_argument(tmp_path, call, offender):
    with warnings.catch_warnings():
        warnings.simplefilter("error")                   # a ComplexWarning or an overflow is a failure
        with pytest.raises(ValueError) as exc:
            call(tmp_path)
    assert offender in str(exc.value), str(exc.value)
    assert "\n" not in str(exc.value)


def test_there_are_enough_cases():
    """The issue asks for > 150 bad inputs across the classes: count them (the subprocess ones run the same
    commands for real)."""
    assert len(CLI) + len(API) + len(SUBPROCESS) > 150


# ------------------------------------------------------------------------------------------ silent nonsense
@pytest.mark.parametrize("name", ["dukf", "dekf", "jukf", "jekf", "pf-ukf", "dukf-paper", "dekf-paper"])
def test_the_step_that_takes_a_belief_out_of_range_is_the_step_flagged(name):
    """An input of 1e12 (a slip ratio no tyre has): the step it drives is flagged diverged (ABSURD) -- before,
    the belief it produced (vx ~ 1e62, or a state std ~ 1e18 m/s) reported healthy until the next step."""
    from estimators.core.health import ABSURD

    est = _est(name)
    est.reset(seed=0)
    ok = est.step(U, Z)
    assert not ok.health.diverged[0]
    e = est.step([1e12, 0.0, 0.0, 0.0, 0.0], Z)
    assert e.health.diverged[0] and e.health.divergence[0] & ABSURD
    assert "physical range" in " ".join(e.health.reasons(0))
    assert est.step(U, Z).health.diverged[0]               # sticky
    assert not est.reset(seed=0).health.diverged[0]        # until the run is restarted


def test_a_representable_extreme_prior_never_reports_an_infinite_std_with_health_clear():
    """The largest prior the rule lets through: every estimate's std is finite, or the run is flagged."""
    from estimators.core.arguments import representable_prior

    top = 4.5e152                                          # just inside the range the rule states for a 30 % std
    representable_prior(np.array([[top]]), np.array([[0.3]]), ("m",))
    est = _est()
    e = est.reset(theta0={"m": top})
    for _ in range(50):
        sd = e.params_std["m"][0]
        assert np.isfinite(sd) or e.health.diverged[0]
        e = est.step(U, Z)


def test_strict_json_has_no_nan_or_infinity_and_says_what_was_replaced():
    from estimators.apps.cli.common import strict_json

    def refuse(c):
        raise ValueError(f"non-standard JSON constant {c}")

    s = strict_json({"a": float("inf"), "b": [1.0, np.nan], "c": {"m": np.float64(-np.inf)}, "d": np.int64(3),
                     "e": np.array([1.0, 2.0]), "f": np.bool_(True)})
    o = json.loads(s, parse_constant=refuse)
    assert o["a"] is None and o["b"] == [1.0, None] and o["c"]["m"] is None and o["d"] == 3 and o["f"] is True
    assert o["non_finite"] == {"a": "+inf", "b[1]": "nan", "c.m": "-inf"}
    # negative control: the standard library's own dumps would emit the constants the parser refuses
    with pytest.raises(ValueError, match="non-standard"):
        json.loads(json.dumps({"a": float("inf")}), parse_constant=refuse)


@pytest.mark.parametrize("argv", [["run", "--json", "--duration", "0.5"],
                                  ["run", "--json", "--duration", "0.5", "--model", "kinematic"],
                                  ["estimate", "--json", "--no-crlb", "--data", "{tmp}/ok.csv"]])
def test_every_json_output_is_strict(tmp_files, capsys, argv):
    """``nis_mean`` and friends are NaN in such short runs: the output is still RFC 8259 JSON."""
    argv = [a.replace("{tmp}", str(tmp_files)) for a in argv]
    assert main(argv) == 0

    def refuse(c):
        raise ValueError(c)

    json.loads(capsys.readouterr().out, parse_constant=refuse)
