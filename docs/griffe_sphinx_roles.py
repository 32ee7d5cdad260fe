"""Griffe extension: the docstrings' Sphinx cross-reference roles as links in the API pages.

The code's docstrings are Google style with Sphinx roles inline (``:class:`~eahrl.sim.EnvState```,
``:func:`eahrl.sim.core.step```). Before a docstring is parsed, each role becomes an optional
mkdocs-autorefs reference: a link where the API pages document the object, its name in code
where they do not. ``~`` shows the last part of the name, as in Sphinx; ``title <target>``
shows the title.
"""

from __future__ import annotations

import re

import griffe

_ROLE = re.compile(r":(?:py:)?(?:class|func|meth|mod|data|attr|obj|exc|const):`([^`]+)`")


def _reference(match: re.Match, obj: griffe.Object | None = None) -> str:
    text = match.group(1).strip()
    explicit = re.fullmatch(r"(.+?)\s*<([^>]+)>", text)
    if explicit:
        title, target = explicit.group(1), explicit.group(2)
    else:
        target = text.lstrip("!")
        title = target[1:].rsplit(".", 1)[-1] if target.startswith("~") else target
    identifier = target.lstrip("~.").removesuffix("()")
    if obj is not None:  # a name in the docstring's scope: its full path (``EnvState``)
        try:
            identifier = obj.resolve(identifier)
        except Exception:  # not a name there: kept as written
            pass
    return f'<autoref identifier="{identifier}" optional>`{title}`</autoref>'


def convert(text: str, obj: griffe.Object | None = None) -> str:
    """``text`` with every Sphinx role written as an optional autorefs reference; names are
    resolved in the scope of ``obj``, the object the docstring belongs to."""
    return _ROLE.sub(lambda match: _reference(match, obj), text)


class SphinxRoles(griffe.Extension):
    """Rewrite the roles of every docstring griffe loads."""

    def on_object(self, *, obj: griffe.Object, **kwargs) -> None:
        if obj.docstring is not None:
            obj.docstring.value = convert(obj.docstring.value, obj)
