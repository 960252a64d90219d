"""``vehicle-estimation calibrate``: error paths, and its table equals the Python API's numbers."""

import csv
import json

import pytest

from estimators.apps.cli import main
from estimators.apps.experiments.calibration import calibrate


def test_json_and_files_equal_the_python_api(capsys, tmp_path):
    out = tmp_path / "cal"
    assert main(["calibrate", "--estimators", "jekf", "--model", "kinematic", "--runs", "3", "--duration", "10",
                 "--out", str(out), "--json", "--quiet", "--markdown", str(tmp_path / "page.md")]) == 0
    res = json.loads(capsys.readouterr().out)["results"]
    ref = calibrate("jekf", "kinematic", 3, duration=10.0, seed=0).summary()
    assert res[0]["coverage_2sigma"] == ref["coverage_2sigma"]
    assert res[0]["max_abs_z"] == pytest.approx(ref["max_abs_z"], rel=1e-12)
    with open(out / "calibration.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert [r["parameter"] for r in rows] == ["lf", "lr"]
    assert float(rows[0]["coverage_2sigma"]) == pytest.approx(ref["coverage_2sigma"]["lf"])
    assert (out / "calibration.png").stat().st_size > 1000 and "| jekf | kinematic | 12 |" in \
        (out / "calibration.md").read_text()
    page = (tmp_path / "page.md").read_text()      # --markdown: the stamp, then the table without its figure
    assert page.startswith("Written 20") and "`vehicle-estimation calibrate --estimators jekf" in page.splitlines()[0]
    assert "| jekf | kinematic | 12 |" in page and "calibration.png" not in page and "\n## Calibration" in page
