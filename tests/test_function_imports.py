"""Imports inside functions only for the optional or heavy extras: every import of this project's own modules,
of the standard library and of numpy stands at the top of its module (where the import-linter contracts and a
reader see it). The list of extras is the one place that allows a lazy import; each module says why."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: the libraries a function may import (heavy to load, or an optional extra): matplotlib, highway-env, pyarrow,
#: pandas, scipy, ray, numba and llvmlite, jax and dynamax, cma, tqdm
EXTRAS = frozenset({"matplotlib", "highway_env", "pyarrow", "pandas", "scipy", "ray", "numba", "llvmlite", "jax",
                    "dynamax", "cma", "tqdm"})


def function_imports(source: str) -> list[tuple[int, str, bool]]:
    """Each import statement inside a function (or lambda) body of ``source``: ``(line, statement, allowed)``,
    allowed when every module it names is one of :data:`EXTRAS` (a relative import never is)."""
    found: list[tuple[int, str, bool]] = []

    def visit(node: ast.AST, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if in_function and isinstance(child, (ast.Import, ast.ImportFrom)):
                if isinstance(child, ast.Import):
                    tops = [a.name.split(".")[0] for a in child.names]
                else:
                    tops = [(child.module or "").split(".")[0] if child.level == 0 else "."]
                found.append((child.lineno, ast.unparse(child), all(t in EXTRAS for t in tops)))
            visit(child, in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)))

    visit(ast.parse(source), False)
    return found


def _project_modules() -> list[Path]:
    return sorted(p for pkg in ("estimators", "vehicle_env") for p in (ROOT / pkg).rglob("*.py"))


def test_functions_import_only_the_extras():
    modules = _project_modules()
    assert len(modules) > 100                      # the packages were found
    internal = [f"{p.relative_to(ROOT)}:{line}: {stmt}" for p in modules
                for line, stmt, allowed in function_imports(p.read_text()) if not allowed]
    assert not internal, "\n".join(internal)


def test_the_check_sees_an_internal_import_inside_a_function():
    """Negative control on a synthetic module: a project, a relative, a stdlib and a numpy import inside functions
    (a nested one and a method's too) are found; the module level's and an extra's are allowed."""
    source = '''
import os
from estimators.core import base

def f():
    import matplotlib.pyplot as plt
    from scipy.stats import chi2
    from estimators.core.params import prior_draw
    return plt, chi2, prior_draw

class C:
    def m(self):
        def inner():
            from .kernel import step
            import numpy as np, numba
        import json
        return inner
'''
    found = function_imports(source)
    assert [(line, allowed) for line, _, allowed in found] == [(6, True), (7, True), (8, False), (14, False),
                                                               (15, False), (16, False)]
    assert "numba" in found[4][1]                  # one non-extra name in a statement is enough
