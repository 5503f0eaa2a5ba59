"""The documentation: the site builds with `mkdocs build --strict` (a broken
link, a missing page or a bad anchor fails it), its made pages are there, and
the README stays a front door."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from tests.conftest import ROOT


def build(config: Path, site: Path) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "mkdocs", "build", "--strict", "-f", str(config), "-d", str(site)],
                          cwd=ROOT, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "NO_MKDOCS_2_WARNING": "1"})


@pytest.fixture(scope="module")
def site(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("site")
    r = build(ROOT / "mkdocs.yml", out)
    assert r.returncode == 0, r.stderr
    return out


def test_the_site_builds_strict_with_its_made_pages(site):
    for page in ("index.html", "tutorial/index.html", "reference/bus/index.html", "reference/robot-model/index.html",
                 "bench/scale/index.html", "benchmarks/index.html"):
        assert (site / page).exists(), page
    # The bench pages keep their figures.
    assert (site / "bench" / "scale_rnnpb.png").exists()
    assert 'src="../scale_rnnpb.png"' in (site / "bench" / "scale" / "index.html").read_text()
    # The bus contract is proto/README.md itself, not a copy that can go stale.
    first = next(ln for ln in (ROOT / "proto" / "README.md").read_text().splitlines() if ln.startswith("## "))
    assert first[3:].split("`")[0].strip() in (site / "reference" / "bus" / "index.html").read_text()


def test_the_cli_reference_has_every_command_and_its_options(site):
    import typer.main

    from palro_cli.main import app

    html = (site / "reference" / "cli" / "index.html").read_text()
    root = typer.main.get_command(app)

    def walk(group, path):
        ctx = group.context_class(group)
        for name in group.list_commands(ctx):
            cmd = group.get_command(ctx, name)
            yield path + [name], cmd
            if hasattr(cmd, "list_commands"):
                yield from walk(cmd, path + [name])

    commands = list(walk(root, ["palro"]))
    assert len(commands) > 40
    for path, cmd in commands:
        assert f"<code>{' '.join(path)}</code>" in html, path
        for p in cmd.params:
            if p.param_type_name == "option" and p.name != "help":
                assert f"<code>{p.opts[0]}</code>" in html, (path, p.opts)


def test_a_broken_link_or_a_missing_page_fails_the_build(tmp_path):
    """The same site with one broken link and one page missing from docs/:
    the build fails and names both (strict mode reports every warning
    before it aborts, so one build shows each)."""
    config = yaml.safe_load((ROOT / "mkdocs.yml").read_text())
    docs = tmp_path / "docs"
    shutil.copytree(ROOT / "docs", docs, ignore=shutil.ignore_patterns("hooks"))
    config.update(docs_dir=str(docs), hooks=[str(ROOT / "docs" / "hooks" / "palro_docs.py")])
    cfg = tmp_path / "mkdocs.yml"
    cfg.write_text(yaml.safe_dump(config))
    with (docs / "tutorial.md").open("a") as f:
        f.write("\nSee [the missing page](no-such-page.md).\n")
    (docs / "choreo.md").unlink()
    r = build(cfg, tmp_path / "site")
    assert r.returncode != 0, r.stderr
    assert "no-such-page.md" in r.stderr and "choreo.md" in r.stderr, r.stderr


def test_the_readme_is_a_front_door():
    text = (ROOT / "README.md").read_text()
    assert len(text.splitlines()) < 150
    quick = text.split("## Quick start", 1)[1].split("\n## ", 1)[0]
    lines = [ln.split("#")[0].strip() for ln in quick.splitlines()]
    assert "make demo" in lines and "make test" in lines, quick
    # Every link into the tree points at a file that is there.
    for target in re.findall(r"\]\(([^)#]+)(?:#[^)]*)?\)", text):
        if not re.match(r"[a-z]+://", target):
            assert (ROOT / target).exists(), target
