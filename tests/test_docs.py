"""The documentation cannot rot.

* ``mkdocs build --strict`` succeeds: a broken link or anchor, a page missing from the nav's files, an
  included file that does not exist or an API reference (mkdocstrings) to a renamed object fails here;
* every ```python block of README.md and docs/**/*.md runs, the blocks of one file in order in one
  namespace (parsed with Sybil), in a temporary working folder, on the numpy reference
  (``VEHICLE_ESTIMATION_NUMBA=0``: no block waits for a kernel to compile). A block that would run long is
  shortened, never skipped: :data:`SHORTEN` lists per file the exact text replacements applied before it
  runs (the Development page documents this fixture), and a replacement whose text is gone fails;
* the README is a front door: at most 200 lines, and every ``docs/...`` file it links exists;
* every results file under docs/results/ carries its stamp (date, machine, command) and every file a page
  includes exists: the numbers on the site come from files that commands write.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
RESULTS = DOCS / "results"

#: a 4-run sweep (1-s runs) written next to the blocks of docs/sweeps.md in place of examples/sweep.toml's 720
QUICK_SWEEP = """
name = "docs-quick"
model = "four-wheel"
estimators = ["dukf"]
profiles = ["multisine"]
duration = 1.0
seeds = 1
[[vehicles]]
name = "compact"
m = 1225.9
[vehicle_ranges]
count = 1
m = [1000.0, 2200.0]
[vary]
measurement_noise_scale = [1.0, 3.0]
"""

#: the quick fixture: per file, exact text replacements applied to its python blocks before they run
SHORTEN: dict[str, dict[str, str]] = {
    "README.md": {"range(6000)": "range(300)"},
    "docs/sweeps.md": {'load_spec("examples/sweep.toml")': 'load_spec("docs_quick_sweep.toml")',
                       "workers=2": "workers=1"},
    "docs/logs.md": {"duration=30.0": "duration=3.0"},
    "docs/environments.md": {"range(3000)": "range(300)"},
}


def _doc_files() -> list[Path]:
    return [ROOT / "README.md"] + sorted(p for p in DOCS.rglob("*.md") if RESULTS not in p.parents)


def _rel(p: Path) -> str:
    return p.relative_to(ROOT).as_posix()


# ------------------------------------------------------------------------------------------------ the site
def test_mkdocs_build_strict(tmp_path):
    pytest.importorskip("mkdocs", reason="the docs extra (pip install -e '.[docs]', part of '.[test]')")
    env = {**os.environ, "NO_MKDOCS_2_WARNING": "1"}
    proc = subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-d", str(tmp_path / "site")],
                          cwd=ROOT, capture_output=True, text=True, env=env, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-6000:]
    site = tmp_path / "site"
    # the pages of the nav, the generated API reference and an included results table made it into the site
    for page in ("index.html", "environments/index.html", "estimators/index.html", "paper/index.html",
                 "api/core/index.html", "performance/index.html", "rl/index.html"):
        assert (site / page).is_file(), page
    assert "estimators.core.base.Estimator" in (site / "api/core/index.html").read_text()
    assert "dukf_step_speedup" in (site / "performance/index.html").read_text() or \
        "dual UKF step" in (site / "performance/index.html").read_text()
    # Gymnasium's docstring sections of the environment classes are on the API page
    env_page = (site / "api/vehicle_env/index.html").read_text()
    for section in ("Description", "Action Space", "Observation Space", "Rewards", "Starting State",
                    "Episode End", "Arguments", "Version History"):
        assert section in env_page, section


GYM_SECTIONS = ("Description", "Action Space", "Observation Space", "Rewards", "Starting State", "Episode End",
                "Arguments", "Version History")


def _missing_sections(doc: str | None) -> list[str]:
    return [s for s in GYM_SECTIONS if not re.search(rf"^\s*## {s}\s*$", doc or "", re.M)]


@pytest.mark.parametrize("path", ["vehicle_env.envs.four_wheel.FourWheelVehicleEnv",
                                  "vehicle_env.envs.kinematic.KinematicBicycleEnv",
                                  "estimators.apps.rl.excitation.VehicleExcitationEnv",
                                  "estimators.apps.rl.excitation.KinematicExcitationEnv",
                                  "estimators.apps.rl.tracking.VehicleTrackingEnv"])
def test_env_classes_have_gymnasium_sections(path):
    """Every environment class's own docstring has Gymnasium's sections as headings (as cartpole.py), in order."""
    import importlib

    mod, _, name = path.rpartition(".")
    cls = getattr(importlib.import_module(mod), name)
    doc = cls.__dict__.get("__doc__")
    assert not _missing_sections(doc), f"{path}: missing {_missing_sections(doc)}"
    at = [re.search(rf"^\s*## {s}\s*$", doc, re.M).start() for s in GYM_SECTIONS]
    assert at == sorted(at), f"{path}: the sections are not in Gymnasium's order"
    assert doc != importlib.import_module(mod).__doc__, f"{path}: the docstring is the module's"


def test_section_check_fails_on_a_missing_section():
    """Negative control: a docstring without its Version History is caught."""
    doc = "\n".join(f"    ## {s}\n\n    text" for s in GYM_SECTIONS[:-1])
    assert _missing_sections(doc) == ["Version History"]


# ------------------------------------------------------------------------------------------------ code blocks
def _blocks(path: Path):
    from sybil import Sybil
    from sybil.parsers.markdown import PythonCodeBlockParser

    return list(Sybil(parsers=[PythonCodeBlockParser()]).parse(path))


def _files_with_code() -> list[str]:
    try:
        return [_rel(p) for p in _doc_files() if _blocks(p)]
    except ImportError:       # collected without the docs extra: the test below says why it skips
        return [_rel(p) for p in _doc_files() if "```python" in p.read_text()]


@pytest.mark.parametrize("name", _files_with_code())
def test_code_blocks_run(name, tmp_path, monkeypatch):
    pytest.importorskip("sybil", reason="the docs extra (pip install -e '.[docs]', part of '.[test]')")
    import matplotlib

    matplotlib.use("Agg")
    path = ROOT / name
    blocks = _blocks(path)
    assert blocks, f"{name}: no python block"
    shorten = SHORTEN.get(name, {})
    text = "".join(str(b.parsed) for b in blocks)
    for old in shorten:
        assert old in text, f"{name}: the quick fixture's {old!r} is no longer in its python blocks"
    monkeypatch.setenv("VEHICLE_ESTIMATION_NUMBA", "0")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    monkeypatch.setenv("VEHICLE_ESTIMATION_CACHE", str(tmp_path / "cache"))   # highway-env recordings
    monkeypatch.chdir(tmp_path)
    (tmp_path / "examples").symlink_to(ROOT / "examples", target_is_directory=True)
    (tmp_path / "docs_quick_sweep.toml").write_text(QUICK_SWEEP)
    ns: dict = {"__name__": "__docs__"}
    import matplotlib.pyplot as plt

    try:
        for b in blocks:
            src = str(b.parsed)
            for old, new in shorten.items():
                src = src.replace(old, new)
            code = compile("\n" * b.line + src, str(path), "exec")   # tracebacks point at the file's lines
            exec(code, ns)
    finally:
        plt.close("all")


def test_quick_fixture_names_real_files():
    for name in SHORTEN:
        assert (ROOT / name).is_file(), name


# ------------------------------------------------------------------------------------------------ README
def test_readme_is_a_front_door():
    text = (ROOT / "README.md").read_text()
    lines = text.splitlines()
    assert len(lines) <= 200, f"README.md has {len(lines)} lines (at most 200: the rest belongs on a page)"
    links = re.findall(r"\]\((docs/[^)#\s]+)(?:#[^)]*)?\)", text)
    assert links, "the README links into the docs"
    missing = [link for link in links if not (ROOT / link).exists()]
    assert not missing, f"README.md links to missing files: {missing}"
    # the two set-up commands, in order
    first, second = text.find("pip install . && vehicle-estimation reproduce"), text.find(
        'pip install -e ".[test]" && python -m pytest')
    assert 0 <= first < second


def test_readme_link_check_fails_on_a_missing_file(tmp_path):
    """Negative control of the link check above."""
    text = "see [the page](docs/no-such-page.md) and [ok](docs/index.md)"
    links = re.findall(r"\]\((docs/[^)#\s]+)(?:#[^)]*)?\)", text)
    assert [link for link in links if not (ROOT / link).exists()] == ["docs/no-such-page.md"]


# ------------------------------------------------------------------------------------------------ numbers
STAMP = re.compile(r"^(Written|Measured) (\d{4}-\d{2}-\d{2})[T ]\S* on (.+?) \((\d+) cores.*?`(vehicle-estimation "
                   r"[^`]+|python examples/[^`]+)`", re.S | re.M)


def _stamp_ok(text: str) -> bool:
    head = "\n".join(text.splitlines()[:4])
    return bool(STAMP.search(head))


def _results_md() -> list[Path]:
    return sorted(RESULTS.rglob("*.md"))


def test_results_files_carry_their_stamp():
    files = _results_md()
    assert {p.parent.name for p in files} >= {"reproduce", "calibrate", "bench", "rl-bench", "rl"}
    bad = [_rel(p) for p in files if not _stamp_ok(p.read_text())]
    assert not bad, f"results files without the stamp (date, machine, cores, command): {bad}"


def test_stamp_check_fails_without_a_stamp():
    """Negative controls of the stamp check: a hand-typed table, a stamp without its command or machine."""
    assert not _stamp_ok("| a | b |\n|---|---|\n| 1 | 2 |\n")
    assert not _stamp_ok("Written 2026-12-21T10:00:00+00:00 on AMD EPYC (2 cores): no command.\n")
    assert not _stamp_ok("Written on AMD EPYC (2 cores): `vehicle-estimation bench`.\n")
    assert _stamp_ok("Written 2026-12-21T10:00:00+00:00 on AMD EPYC (2 cores, 1-min load average 1.0), Python "
                     "3.11.7: `vehicle-estimation bench --markdown t.md`.\n")


def test_every_included_file_exists_and_is_a_results_file():
    """A page includes results files, or a marked section of the README (the first run, one source)."""
    includes = []
    for page in _doc_files():
        includes += [(page, inc) for inc in re.findall(r'^--8<-- "([^"]+)"', page.read_text(), re.M)]
    assert any(inc.startswith("docs/results/") for _, inc in includes), "the pages include their results tables"
    for page, inc in includes:
        path, _, section = inc.partition(":")
        assert (ROOT / path).is_file(), f"{_rel(page)} includes {inc}, which does not exist"
        if path == "README.md":
            assert f"--8<-- [start:{section}]" in (ROOT / path).read_text(), f"{_rel(page)} includes {inc}"
        else:
            assert path.startswith("docs/results/"), f"{_rel(page)} includes {inc}: results live in docs/results/"


def test_the_stamp_the_commands_write(tmp_path):
    """``--markdown`` writes the stamp the check above accepts (``bench --from-json``: measures nothing)."""
    from estimators.apps.cli import main

    out = tmp_path / "table.md"
    assert main(["bench", "--from-json", str(RESULTS / "bench" / "bench.json"), "--markdown", str(out)]) == 0
    text = out.read_text()
    assert _stamp_ok(text) and "read from" in text and "| (a) dual UKF step, B=1 |" in text
    assert main(["bench", "--from-json", str(ROOT / "README.md"), "--markdown", str(out)]) == 2
