"""A griffe extension (mkdocs.yml, mkdocstrings' ``extensions``): the docstrings' reST-isms as
the Markdown that mkdocstrings renders.

* Sphinx roles (``:class:`~nsmooth_envs.env.TrackingEnv```, ``:func:`make```, ``:data:`OBS```)
  become autorefs cross-references (``[`TrackingEnv`][nsmooth_envs.env.TrackingEnv]``), resolved in
  the scope of the documented object (``scoped_crossrefs``); one that resolves to nothing the
  site documents is a warning, so a stale reference fails the strict build. A role naming
  another project's object (``gymnasium.Env``), a builtin (``ValueError``) or a private name
  becomes plain code: the site has no inventory of the others and documents no private name.
* The readings' tags (``[A7]``, ``[A10: 0.5]``) link to their section of the "Reading the paper"
  page (``docs/paper.md``, anchors ``a1``, ``a2``, ...): a tag without a section fails the build.
* Indentation is doubled: the docstrings nest lists by two spaces (reST), Python-Markdown by four.
* A keyword taken through ``**kwargs`` (``PID(plant, **gains)`` documents ``:param kp:``) is
  listed under "Keyword arguments" in the text: griffe would otherwise warn that ``kp`` is not in
  the signature, as it rightly does for a ``:param:`` that names nothing.
"""

from __future__ import annotations

import builtins
import re
from collections.abc import Callable
from typing import Any

import griffe

OUR_PACKAGES = ("nsmooth_envs", "nsmooth")  # top-level import names: nsmooth.controllers, nsmooth.agents
PENDING_REFS: dict[str, str] = {
    # stale references in files another change is editing, shown as code until fixed there
}
PARAM = re.compile(r"^:(?:param|parameter|arg|argument|key|keyword) (?P<name>\w+):\s*(?P<text>.*)$")
ROLE = re.compile(r":(?:py:)?(?:mod|func|class|meth|attr|data|obj|exc|const):`(?P<body>[^`]+)`")
LEADING = re.compile(r"^( +)", flags=re.MULTILINE)
TAG_GROUP = re.compile(r"\[(?P<inner>A\d{1,2}\b[^\]]*)\]")
TAG = re.compile(r"\bA(\d{1,2})\b")
CODE_SPAN = re.compile(r"(`+)(?!`).+?(?<!`)\1(?!`)", flags=re.DOTALL)


def link_tags(text: str) -> str:
    """``[A7, A8]`` as ``\\[[A7][a7], [A8][a8]\\]`` (escaped brackets around the links), but not
    inside a code span."""

    spans = [m.span() for m in CODE_SPAN.finditer(text)]

    def link(match: re.Match) -> str:
        if any(start <= match.start() < end for start, end in spans):
            return match[0]
        return "\\[" + TAG.sub(lambda m: f"[A{m[1]}][a{m[1]}]", match["inner"]) + "\\]"

    return TAG_GROUP.sub(link, text)


def _target(body: str) -> tuple[str, str]:
    """``(title, identifier)`` of a role's body: ``title <target>``, ``~a.b`` (title ``b``) or
    ``a.b`` (title ``a.b``); Sphinx's leading ``.`` (search) is dropped."""
    explicit = re.fullmatch(r"(?P<title>.+?)\s*<(?P<target>[^>]+)>", body)
    if explicit:
        return explicit["title"], explicit["target"].lstrip("~.")
    target = body.lstrip("~.")
    title = target.rsplit(".", 1)[-1] if body.startswith("~") else target
    return title, target


def markdown_docstring(text: str, resolve: Callable[[str], str] | None = None) -> str:
    """A docstring's text with roles as cross-references and list indentation doubled.

    :param resolve: maps a role's target to the identifier to link (default: unchanged, for
        mkdocstrings to resolve in the object's scope); a target outside our packages is code
    """

    def crossref(match: re.Match) -> str:
        title, target = _target(match["body"])
        target = resolve(target) if resolve else target
        private = any(part.startswith("_") for part in target.split("."))
        foreign = "." in target and target.split(".", 1)[0] not in OUR_PACKAGES
        if private or foreign or target in vars(builtins) or target in PENDING_REFS:
            return f"`{title}`"
        return f"[`{title}`][{target}]"

    return LEADING.sub(lambda m: m[1] * 2, link_tags(ROLE.sub(crossref, text)))


def keywords_as_text(text: str, parameters: list[str], var_keyword: str) -> str:
    """``:param name:`` fields for names not in ``parameters`` (taken through ``**var_keyword``)
    moved into a "Keyword arguments" list at the end of the text."""
    kept, keywords, current = [], [], None
    for line in text.splitlines():
        match = PARAM.match(line)
        if match and match["name"] not in parameters:
            current = [f"* `{match['name']}`: {match['text']}"]
            keywords.append(current)
        elif current is not None and line.startswith(" "):
            current.append(line)
        else:
            current = None
            kept.append(line)
    if not keywords:
        return text
    listing = "\n".join("\n".join(item) for item in keywords)
    return "\n".join(kept).rstrip() + f"\n\nKeyword arguments (through `**{var_keyword}`):\n\n{listing}\n"


class RolesToCrossrefs(griffe.Extension):
    """Rewrite every docstring of our packages as :func:`markdown_docstring` and
    :func:`keywords_as_text` do, before mkdocstrings parses it."""

    def on_package(self, *, pkg: griffe.Module, **kwargs: Any) -> None:
        """Once a package is loaded (classes know their ``__init__``): rewrite its docstrings."""
        if pkg.path in OUR_PACKAGES:
            self._rewrite(pkg)

    def _rewrite(self, obj: griffe.Object) -> None:
        if obj.docstring is not None:
            text = obj.docstring.value
            parameters = getattr(obj, "parameters", None) if obj.is_function or obj.is_class else None
            if parameters is not None:
                starred = [p.name for p in parameters if p.kind is griffe.ParameterKind.var_keyword]
                if starred:
                    text = keywords_as_text(text, [p.name for p in parameters], starred[0])
            obj.docstring.value = markdown_docstring(text)
        for member in obj.members.values():
            if not member.is_alias:
                self._rewrite(member)
