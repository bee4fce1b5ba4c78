"""Griffe extension: the reStructuredText habits of percorr's docstrings, as Markdown.

* Roles (``:class:`~percorr.runtime.RiskFunction```, ``:meth:`step```): Markdown has none, so
  the site shows them as inline code, with the short name when the target starts with ``~``, as
  Sphinx would.
* A literal block announced by ``::`` at the end of a line: the indented block is already a
  Markdown code block, so the line ends in one colon. A line that is a Google section title
  (``Example::``) keeps both, so that the block is not parsed as the section's text.
"""

from __future__ import annotations

import re
from typing import Any

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|attr|data|obj|exc|const):`(~?)([^`]+)`")
_LITERAL = re.compile(r"^(?P<line>[ \t]*(?P<text>\S[^\n]*?))::$", re.MULTILINE)
_SECTIONS = frozenset(
    "args arguments attributes example examples note notes parameters params raises returns"
    " todo warning warnings warns yields".split()
)


def _code(match: re.Match[str]) -> str:
    short, target = match.group(1), match.group(2)
    return f"`{target.rsplit('.', 1)[-1] if short else target}`"


def _literal(match: re.Match[str]) -> str:
    if match.group("text").strip().lower() in _SECTIONS:
        return match.group(0)
    return match.group("line") + ":"


class RstToMarkdown(griffe.Extension):
    def on_object(self, *, obj: griffe.Object, loader: griffe.GriffeLoader, **kwargs: Any) -> None:
        if obj.docstring is not None and ":" in obj.docstring.value:
            text = _ROLE.sub(_code, obj.docstring.value)
            obj.docstring.value = _LITERAL.sub(_literal, text)
