"""MkDocs hook: the docstrings' Sphinx roles read as code on the API pages.

The docstrings are Google style (mkdocstrings' ``docstring_style: google``) and cross-reference with Sphinx
roles (``:func:`make```, ``:class:`~vehicle_env.params.VehicleParams```), which mkdocstrings leaves as text:
``:func:<code>make</code>``. This hook drops the role, keeps the code, and shortens ``~a.b.C`` to ``C`` and
``title <target>`` to ``title``, as Sphinx shows them.
"""

from __future__ import annotations

import re

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|exc|obj|const|ref|doc|term):<code>([^<]*)</code>")


def _shown(target: str) -> str:
    m = re.fullmatch(r"(.*?)\s*&lt;[^&]*&gt;", target)
    if m:
        return m.group(1)
    if target.startswith("~"):
        return target[1:].rsplit(".", 1)[-1]
    return target


def on_page_content(html: str, **_) -> str:
    return _ROLE.sub(lambda m: f"<code>{_shown(m.group(1))}</code>", html)
