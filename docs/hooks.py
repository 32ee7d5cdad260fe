"""MkDocs hook: the repository's own Markdown pages in the site, their links kept working.

``README.md`` is the home page (``index.md``); ``CHANGELOG.md``, ``tests/README.md`` and the
committed result reports are pages at their repository paths, with the images they show. Each
is read from the repository at build time, so nothing is copied by hand.

Every page's links are written for GitHub, relative to the page's file in the repository: the
README links ``docs/wind.md``, a report shows ``fig5_reward.png`` beside it. Here each link
is resolved against the page's repository path and rewritten relative to the page's place in
the site, where ``docs/X`` is ``X``. A link to a file that is neither under ``docs/`` nor one
of the pages or images added here is left as written, so ``mkdocs build --strict`` names it.
"""

from __future__ import annotations

import posixpath
import re
from pathlib import Path

from mkdocs.structure.files import File, Files

REPO = Path(__file__).resolve().parent.parent

#: Repository Markdown files outside ``docs/`` shown as pages: repository path -> site path.
PAGES = {
    "README.md": "index.md",
    "CHANGELOG.md": "CHANGELOG.md",
    "tests/README.md": "tests/README.md",
    "results/paper/report.md": "results/paper/report.md",
    "results/ablations/ablations.md": "results/ablations/ablations.md",
}
IMAGE_SUFFIXES = (".png", ".svg", ".jpg", ".jpeg", ".gif")

# An inline link or image target: ](target) or ](target "title"); a reference definition.
_INLINE = re.compile(r"(\]\()([^)\s]+)((?:\s+\"[^\"]*\")?\))")
_REFERENCE = re.compile(r"^( {0,3}\[[^\]]+\]:\s*)(\S+)", re.MULTILINE)
_FENCE = re.compile(r"^ {0,3}(```|~~~)")

# site path -> repository path, for every page this build shows (filled by on_files)
_repo_path_of: dict[str, str] = {}
# repository path -> site path, for every file outside docs/ this build shows
_site_path_of: dict[str, str] = {}


def _is_local(target: str) -> bool:
    return not (target.startswith(("#", "/")) or re.match(r"^[A-Za-z][A-Za-z0-9+.-]*:", target))


def _targets(markdown: str):
    """The local link targets of a page, outside fenced code."""
    in_fence = False
    for line in markdown.splitlines():
        if _FENCE.match(line):
            in_fence = not in_fence
            continue
        if in_fence:
            continue
        for m in _INLINE.finditer(line):
            yield m.group(2)
        for m in _REFERENCE.finditer(line):
            yield m.group(2)


def on_files(files: Files, config) -> Files:
    _repo_path_of.clear()
    _site_path_of.clear()
    for file in files:
        _repo_path_of[file.src_uri] = f"docs/{file.src_uri}"
    for repo_path, site_path in PAGES.items():
        existing = files.get_file_from_path(site_path)
        if existing is not None:  # a docs/ file of the same site path would be shadowed
            raise ValueError(f"docs/{site_path} and {repo_path} are both the site's {site_path}")
        source = REPO / repo_path
        files.append(File.generated(config, site_path, abs_src_path=str(source)))
        _repo_path_of[site_path] = repo_path
        _site_path_of[repo_path] = site_path
        # the images the page shows, at the same place beside it
        base = posixpath.dirname(repo_path)
        for target in _targets(source.read_text(encoding="utf-8")):
            path = target.split("#", 1)[0]
            if not _is_local(path) or not path.lower().endswith(IMAGE_SUFFIXES):
                continue
            image = posixpath.normpath(posixpath.join(base, path))
            if image.startswith("docs/") or image in _site_path_of:
                continue
            if (REPO / image).is_file():
                files.append(File.generated(config, image, abs_src_path=str(REPO / image)))
                _site_path_of[image] = image
    return files


def _rewrite(target: str, repo_page: str, site_page: str) -> str:
    path, hash_, anchor = target.partition("#")
    if not path or not _is_local(path):
        return target
    repo_target = posixpath.normpath(posixpath.join(posixpath.dirname(repo_page), path))
    if repo_target.startswith("docs/"):
        site_target = repo_target[len("docs/"):]
    elif repo_target in _site_path_of:
        site_target = _site_path_of[repo_target]
    else:
        return target  # not in the site: left for mkdocs to report
    relative = posixpath.relpath(site_target, posixpath.dirname(site_page) or ".")
    return relative + hash_ + anchor


def on_page_markdown(markdown: str, page, config, files) -> str:
    site_page = page.file.src_uri
    repo_page = _repo_path_of.get(site_page)
    if repo_page is None:
        return markdown
    out, in_fence = [], False
    for line in markdown.split("\n"):
        if _FENCE.match(line):
            in_fence = not in_fence
        elif not in_fence:
            line = _INLINE.sub(
                lambda m: m.group(1) + _rewrite(m.group(2), repo_page, site_page) + m.group(3),
                line)
            line = _REFERENCE.sub(
                lambda m: m.group(1) + _rewrite(m.group(2), repo_page, site_page), line)
        out.append(line)
    return "\n".join(out)
