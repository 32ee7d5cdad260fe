"""The documentation site builds with no warning (`make docs`: mkdocs build --strict).

Skipped without the docs extra (``pip install -e ".[docs]"``)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("mkdocs")
pytest.importorskip("material")
pytest.importorskip("mkdocstrings_handlers.python")
pytest.importorskip("mdx_truly_sane_lists")

ROOT = Path(__file__).resolve().parent.parent


def test_the_site_builds_strict_with_the_readme_home_and_the_api(tmp_path):
    site = tmp_path / "site"
    result = subprocess.run(
        [sys.executable, "-m", "mkdocs", "build", "--strict", "--site-dir", str(site)],
        cwd=ROOT, capture_output=True, text=True, timeout=300,
        env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})
    assert result.returncode == 0, result.stdout + result.stderr
    home = (site / "index.html").read_text(encoding="utf-8")
    # the README's links into docs/ point at the site's pages, its figure at the site's copy
    assert 'href="wind.html"' in home and 'src="figures/demo_mission.png"' in home
    assert 'href="docs/' not in home
    api = (site / "api" / "sim.html").read_text(encoding="utf-8")
    assert 'id="eahrl.sim.step"' in api and 'id="eahrl.sim.reset"' in api
    assert ":class:`" not in api and ":func:`" not in api  # roles became references
    assert (site / "results" / "paper" / "fig5_reward.png").is_file()
