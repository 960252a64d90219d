"""Every example runs (shortened) and does what it says, so the examples cannot rot."""

import runpy
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _main(name):
    return runpy.run_path(str(EXAMPLES / name), run_name="example")["main"]


def test_online_loop_estimates_move_towards_the_hidden_truth(capsys):
    estimates = _main("online_loop.py")(["--duration", "12", "--seed", "2"])
    out = capsys.readouterr().out
    assert "true: m 1700 kg" in out and "dukf" in out and "pf-ukf" in out
    for name, est in estimates.items():
        # from the paper's guess (m 11.8 %, Cx 20 %, Cy 20 % off) to within 1.5 % after 12 s: measured on this seed
        # 0.16-0.76 % (dukf m 0.50, Cx 0.73, Cy 0.21 %; pf-ukf 0.65, 0.76, 0.16 %), the bound twice the largest
        # (the seed is fixed; the compiled and numpy backends agree to 1e-9)
        for p, true in (("m", 1700.0), ("Cx", 1.5e5), ("Cy", 5e4)):
            assert abs(est.params[p][0] / true - 1) < 0.015, (name, p, est.params[p][0])
        assert not est.health.diverged[0]


def test_plot_run_writes_a_figure(tmp_path, capsys):
    out = tmp_path / "run.png"
    summary = _main("plot_run.py")(["--duration", "8", "--out", str(out)])
    assert out.read_bytes()[:4] == b"\x89PNG"
    assert summary["true"]["m"] == 1900.0
    assert np.isfinite(list(summary["final"].values())).all()


def test_cascade_example_returns_all_five(capsys):
    res = _main("cascade.py")(["--runs", "2", "--scale", "0.1"])
    out = capsys.readouterr().out
    for n in ("lf", "lr", "m", "Cx", "Cy"):
        assert n in out
        assert res.params[n].shape == (2,)
    # even 30 s of the kinematic phase moves lf, lr from 1.6 / 1.4 towards 1.3 / 1.7
    assert np.all(res.params["lf"] < 1.5) and np.all(res.params["lr"] > 1.5)


def _stamped(text, script):
    first = text.splitlines()[0]
    return first.startswith("Written ") and f"`python examples/{script}" in first and "cores" in first


def test_realistic_checks_write_stamped_tables(tmp_path, capsys):
    """The realistic page's script, shortened: both files stamped with its command line; the log whose inputs the
    plant followed 30 ms late is found at 30 ms, the one without a delay at 0 ms; the healthy drives (model =
    plant) raise no whiteness flag at the default window."""
    _main("realistic_checks.py")(["--runs", "2", "--duration", "12", "--series", "200", "--latency-duration", "10",
                                  "--out", str(tmp_path)])
    lat = (tmp_path / "latency.md").read_text()
    white = (tmp_path / "whiteness.md").read_text()
    assert _stamped(lat, "realistic_checks.py") and _stamped(white, "realistic_checks.py")
    assert "| 0 ms | 0 ms |" in lat and "| 30 ms | 30 ms |" in lat
    healthy = next(line for line in white.splitlines() if line.startswith("| healthy"))
    assert healthy.split("|")[3].strip().startswith("0 of 2"), healthy          # window 1000 steps
    assert "| 1000 | 200 |" in white


def test_highway_identifiability_writes_its_tables(tmp_path, monkeypatch, capsys):
    """The scenarios page's script on one scenario (roundabout-v0, 2 runs; a cold recording cache): the three
    tables, stamped; the roundabout drive is the 30-s one the scenario tests use."""
    monkeypatch.setenv("VEHICLE_ESTIMATION_CACHE", str(tmp_path / "cache"))
    _main("highway_identifiability.py")(["--runs", "2", "--scenarios", "roundabout-v0", "--out", str(tmp_path)])
    text = (tmp_path / "tables.md").read_text()
    assert _stamped(text, "highway_identifiability.py")
    for head in ("### The drives", "### Kinematic model", "### Four-wheel model"):
        assert head in text
    assert "| roundabout-v0 (1) | 30 |" in text
    assert sum(line.startswith("| roundabout-v0 (1) | 1.") for line in text.splitlines()) == 2   # two vehicles
