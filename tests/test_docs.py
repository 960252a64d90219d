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

from _helpers import spec_toml

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
RESULTS = DOCS / "results"

#: a 4-run sweep (1-s runs) written next to the blocks of docs/sweeps.md in place of examples/sweep.toml's 720
QUICK_SWEEP = spec_toml(name="docs-quick", model="four-wheel", estimators=["dukf"], profiles=["multisine"], duration=1.0,
                        seeds=1, vehicles=[{"name": "compact", "m": 1225.9}],
                        vehicle_ranges={"count": 1, "m": [1000.0, 2200.0]}, vary={"measurement_noise_scale": [1.0, 3.0]})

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
    # the docstrings' Sphinx roles are shown as code (docs/hooks.py), not as raw ':func:' text
    raw = [p.relative_to(site).as_posix() for p in (site / "api").rglob("*.html")
           if re.search(r":(class|func|meth|mod|data|attr|exc|obj):<code>", p.read_text())]
    assert not raw, f"raw Sphinx roles on {raw}"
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


#: tables on the pages whose cells may be bare numbers: settings and definitions, not measurements
#: (page, header row as its cells joined by " | ") -> what the numbers are
SETTINGS_TABLES = {
    ("docs/environments.md", "model | state | input | parameters | default dt"): "the models' default time steps",
    ("docs/rl.md", "m [kg] | Cx [N] | Cy [N/rad] | lf [m] | lr [m]"):
        "the passenger-car ranges of the held-out vehicles (vehicle_env.params.PASSENGER_CAR_RANGES)",
}
#: a cell that is only a number with its unit, interval, percentage or spread: what a results table holds
_NUMERIC_CELL = re.compile(r"[\d\s.,;:%()\[\]±×/<>≈~+\-−–]*\d[\d\s.,;:%()\[\]±×/<>≈~+\-−–]*"
                           r"(?:\s*(?:ms|s|%|rad|m/s|Hz|kg|x|×))?")


def _tables(text: str) -> list[list[tuple[int, list[str]]]]:
    """The Markdown tables outside fenced code: per table its rows as ``(line number, cells)``; a code span's
    ``|`` does not split a cell."""
    out, cur, fenced = [], [], False
    for i, line in enumerate(text.splitlines(), 1):
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced and line.lstrip().startswith("|"):
            bare = re.sub(r"`[^`]*`", "`code`", line.replace("\\|", ""))
            cur.append((i, [c.strip() for c in bare.strip().strip("|").split("|")]))
            continue
        if cur:
            out.append(cur)
            cur = []
    if cur:
        out.append(cur)
    return out


def _hand_typed_results(name: str, text: str) -> list[str]:
    """Rows of tables that carry a bare number (a measured-looking cell) and are not listed settings."""
    bad = []
    for table in _tables(text):
        header = " | ".join(table[0][1])
        if (name, header) in SETTINGS_TABLES:
            continue
        for line, row in table[2:]:
            if any(c and c != "`code`" and _NUMERIC_CELL.fullmatch(c.replace("`code`", "").strip()) for c in row):
                bad.append(f"{name}:{line}: {' | '.join(row)}")
                break
    return bad


def test_no_results_table_typed_by_hand():
    """A results table on a page is an included file a command wrote (the stamp check above); a table typed into
    a page may hold words, code and settings, and bare numbers only where it is a listed settings table. A new
    measured table pasted into a page fails here: write it with the command's ``--markdown`` (or an example
    script's stamped file) and include it. Prose is not checked (the review is)."""
    bad = []
    for page in _doc_files():
        bad += _hand_typed_results(_rel(page), page.read_text())
    assert not bad, "tables of numbers typed into a page (include the file a command wrote instead):\n" + \
        "\n".join(bad)
    for name, header in SETTINGS_TABLES:       # the allow-list names tables that exist
        assert any(" | ".join(t[0][1]) == header for t in _tables((ROOT / name).read_text())), (name, header)


def test_hand_typed_table_check_fails_on_a_pasted_results_table():
    """Negative controls: the latency table once typed into the realistic page, a row of the scenarios page's
    first tables and a settings table under another header are caught; a table of words and code is not."""
    latency = ("| true delay | found | 95 % interval | LL(best) - LL(0 ms) | LL(best) - LL(second best) |\n"
               "|---|---|---|---|---|\n| 0 ms | 0 ms | [0, 0] ms | 0 | 60.6 |\n")
    assert _hand_typed_results("docs/realistic.md", latency)
    scen = "| scenario (seed) | m | Cx |\n|---|---|---|\n| merge-v0 (1) | 0.7 (1.4; 1.5) | 0.8 (1.4; 1.3) |\n"
    assert _hand_typed_results("docs/scenarios.md", scen)
    moved = "| model | state | input | parameters | dt |\n|---|---|---|---|---|\n| k | `x` | `u` | `lf` | 0.1 s |\n"
    assert _hand_typed_results("docs/environments.md", moved)
    words = "| field | meaning |\n|---|---|\n| `nis` | NIS of this step, `|z|` in `(B,)` |\n| `dof` | channels |\n"
    assert not _hand_typed_results("docs/estimators.md", words)


def test_the_stamp_the_commands_write(tmp_path):
    """``--markdown`` writes the stamp the check above accepts (``bench --from-json``: measures nothing)."""
    from estimators.apps.cli import main

    out = tmp_path / "table.md"
    assert main(["bench", "--from-json", str(RESULTS / "bench" / "bench.json"), "--markdown", str(out)]) == 0
    text = out.read_text()
    assert _stamp_ok(text) and "read from" in text and "| (a) dual UKF step, B=1 |" in text
    assert main(["bench", "--from-json", str(ROOT / "README.md"), "--markdown", str(out)]) == 2


def test_role_hook_shows_code():
    """The hook's conversions, and the raw form the build check above looks for is what it removes."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("docs_hooks", DOCS / "hooks.py")
    hooks = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(hooks)
    html = ("see :func:<code>make</code>, :class:<code>~vehicle_env.params.VehicleParams</code> and "
            ":meth:<code>prior &lt;estimators.core.base.Estimator.prior_used&gt;</code>")
    out = hooks.on_page_content(html)
    assert out == "see <code>make</code>, <code>VehicleParams</code> and <code>prior</code>"
    assert re.search(r":(class|func|meth):<code>", html) and not re.search(r":(class|func|meth):<code>", out)
