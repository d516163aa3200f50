"""The documentation site (``make docs``): mkdocs + mkdocstrings in strict mode, so a docstring
griffe cannot parse or a reference to a missing object fails here, not on a reader's screen."""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _build(config: Path, site: Path, cwd: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(site)],
                          cwd=cwd, capture_output=True, text=True, timeout=900)


@pytest.mark.slow
def test_docs_build_strict(tmp_path):
    pytest.importorskip("mkdocs", reason="the docs extra is not installed (pip install -e '.[docs]')")
    out = _build(ROOT / "mkdocs.yml", tmp_path / "site", tmp_path)
    assert out.returncode == 0, (out.stdout + out.stderr)[-4000:]
    site = tmp_path / "site"
    api = (site / "api" / "solver" / "index.html").read_text()
    assert "solve_clip" in api and "laplace_blocks" in api  # the reference is built from the docstrings
    assert (site / "notebooks" / "01_quickstart" / "index.html").is_file()  # notebooks rendered as pages
    assert "ddid_jax.api.solve" in (site / "api" / "api" / "index.html").read_text()


@pytest.mark.slow
def test_docs_build_fails_on_a_broken_reference(tmp_path):
    """The strict build is not a formality: a page naming an object that does not exist fails it."""
    pytest.importorskip("mkdocs", reason="the docs extra is not installed (pip install -e '.[docs]')")
    # the site's own configuration, cut to one good page and one page naming a missing module
    # (griffe then loads only what the broken page names: a cheap build)
    docs = tmp_path / "docs"
    docs.mkdir()
    shutil.copy(ROOT / "docs" / "index.md", docs / "index.md")
    (docs / "broken.md").write_text("# Broken\n\n::: ddid_jax.solver.no_such_module\n")
    config = (ROOT / "mkdocs.yml").read_text().replace('paths: ["."]', f'paths: ["{ROOT}"]')
    config = config[: config.index("\nnav:")] + "\nnav:\n  - Home: index.md\n  - Broken: broken.md\n"
    (tmp_path / "mkdocs.yml").write_text(config)
    out = _build(tmp_path / "mkdocs.yml", tmp_path / "site", tmp_path)
    assert out.returncode != 0 and "no_such_module" in (out.stdout + out.stderr), (out.stdout + out.stderr)[-3000:]
