"""The layers point one way: the import-linter contracts of ``pyproject.toml`` hold (and fail on an import that runs
up a layer), and ``import estimators`` loads the library only: no application, no pandas, pyarrow, matplotlib,
highway-env or ray, and it registers no RL task id."""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("pandas", "pyarrow", "matplotlib", "highway_env", "ray")
LIBRARY = ("estimators.core", "estimators.kernels", "estimators.filters", "estimators.analysis")


def _lint(root: Path) -> subprocess.CompletedProcess:
    """``lint-imports`` on the packages under ``root`` with the contracts of this checkout's ``pyproject.toml``."""
    return subprocess.run([sys.executable, "-c", "import sys; from importlinter.cli import lint_imports; "
                           f"sys.exit(lint_imports(config_filename={str(ROOT / 'pyproject.toml')!r}, no_cache=True))"],
                          cwd=root, env={"PYTHONPATH": str(root), "PATH": "/usr/bin:/bin"}, capture_output=True,
                          text=True, timeout=300)


def test_the_import_contracts_hold():
    r = _lint(ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "5 kept, 0 broken" in r.stdout, r.stdout


@pytest.mark.parametrize("module, line, contract", [
    ("estimators/core/base.py", "from estimators.apps.sweep import spec", "the library does not import the applications"),
    ("estimators/filters/gaussian.py", "from estimators.analysis import metrics", "layers"),
    ("vehicle_env/params.py", "import estimators.core.arguments", "the plants do not import the estimators"),
    ("estimators/core/arguments.py", "import pandas", "only where a function needs them"),
    ("estimators/core/health.py", "from estimators.core import base", "no import cycle"),
])
def test_an_import_against_the_layers_breaks_a_contract(tmp_path, module, line, contract):
    """Negative controls: a copy of the packages with one import added that runs up a layer (or makes a cycle)."""
    for pkg in ("estimators", "vehicle_env"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    target = tmp_path / module
    target.write_text(target.read_text() + f"\n{line}  # noqa\n")
    r = _lint(tmp_path)
    assert r.returncode != 0, r.stdout
    text = " ".join(r.stdout.split())          # the report wraps long contract names
    assert re.search(re.escape(contract) + r"(?:(?!KEPT|BROKEN).)* BROKEN", text), r.stdout
    assert re.search(r"Contracts: \d kept, [1-5] broken", text), r.stdout


LOADED = """
import sys
{code}
print("LOADED:" + " ".join(sorted(sys.modules)))
"""


def _loaded(code: str) -> set[str]:
    r = subprocess.run([sys.executable, "-c", LOADED.format(code=code)], capture_output=True, text=True, timeout=300,
                       env={"VEHICLE_ESTIMATION_NUMBA": "0", "PATH": "/usr/bin:/bin",
                            **({"PYTHONPATH": str(ROOT)} if str(ROOT) not in sys.path[0] else {})})
    assert r.returncode == 0, r.stderr
    return set(r.stdout.splitlines()[-1][len("LOADED:"):].split())


def _apps_and_heavy(mods: set[str]) -> list[str]:
    return sorted(m for m in mods if m.startswith("estimators.apps") or m.split(".")[0] in HEAVY)


def test_import_estimators_loads_the_library_only():
    mods = _loaded("import estimators")
    assert {m for m in mods if m.split(".")[0] == "estimators"} == {"estimators"}     # the names load on first use
    assert not _apps_and_heavy(mods)
    # a whole estimation: the registry, a filter, the analysis (the Cramér-Rao bound), still no application
    mods = _loaded("import numpy as np, estimators\n"
                   "from estimators.analysis import runs\n"
                   "est = estimators.make('dukf', batch_size=2); est.reset(); est.step(np.zeros((2, 5)), np.ones((2, 3)))\n"
                   "estimators.fisher_information")
    ours = {m for m in mods if m.split(".")[0] == "estimators"}
    assert ours and all(m == "estimators" or m.startswith(LIBRARY) for m in ours), sorted(ours)
    assert {"estimators.filters.dual.ukf", "estimators.analysis.runs"} <= ours
    assert not _apps_and_heavy(mods), _apps_and_heavy(mods)


def test_the_check_sees_an_application():
    """Negative control: the same check on a process that imported an application finds it and its libraries."""
    found = _apps_and_heavy(_loaded("import estimators.apps.sweep"))
    assert "estimators.apps.sweep" in found and "pyarrow" in found


def test_the_rl_task_ids_are_registered_by_the_rl_package_not_by_the_filters():
    code = ("import gymnasium as gym, estimators\nestimators.make('dukf')\n"
            "print('ids', 'VehicleExcitation-v0' in gym.envs.registry)\n"
            "import estimators.apps.rl\nprint('ids', 'VehicleExcitation-v0' in gym.envs.registry)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                       env={"VEHICLE_ESTIMATION_NUMBA": "0", "PATH": "/usr/bin:/bin"})
    assert r.returncode == 0, r.stderr
    assert [ln for ln in r.stdout.splitlines() if ln.startswith("ids")] == ["ids False", "ids True"]
