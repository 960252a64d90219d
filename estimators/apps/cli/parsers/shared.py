"""The options several subcommands share, added by one function each: one spelling, one default, one help text."""

from __future__ import annotations

from typing import Sequence


def add_markdown(p, what: str, verb: str = "made", headings: bool = False) -> None:
    """``--markdown PATH``: ``what`` (e.g. ``"the table"``) also written to PATH for the documentation."""
    down = "headings one level down and " if headings else ""
    p.add_argument("--markdown", default=None, metavar="PATH",
                   help=f"also write {what} to PATH, {down}after a line that says when, on which machine, with which "
                        f"versions and by which command {'they were' if headings else 'it was'} {verb} (for the "
                        "documentation)")


def add_estimators(p, default: Sequence[str] | str) -> None:
    """``--estimators A,B``: the estimators to run, comma-separated (``default`` the names run without it)."""
    text = default if isinstance(default, str) else ", ".join(default)
    p.add_argument("--estimators", default=None, metavar="A,B", help=f"comma-separated estimators (default: {text})")


def add_estimate(p) -> None:
    """``--estimate NAMES``: the parameters to estimate."""
    p.add_argument("--estimate", default=None, metavar="NAMES",
                   help="comma-separated parameters to estimate (default lf,lr kinematic; m,Cx,Cy four-wheel)")


def add_json(p, what: str = "exactly one JSON object on stdout") -> None:
    """``--json``: the result as one JSON object."""
    p.add_argument("--json", action="store_true", help=f"print {what}")
