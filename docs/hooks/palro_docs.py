"""MkDocs hook (mkdocs.yml `hooks:`): the pages that are made, not written.

At every build, and so in `mkdocs build --strict` of the test suite:
- reference/cli.md, the CLI reference, is generated from the typer app
  (`palro_cli.main.app`) through click: every command, its arguments and
  options with their defaults, environment variables and help. Nobody writes
  it by hand, so it cannot drift from `palro --help`.
- reference/bus.md and reference/robot-model.md are proto/README.md and
  sim/README.md, read where they live.
- bench/NAME.md are bench/results/NAME.md with their figures, as the benches
  wrote them; a result that mkdocs.yml does not list is added to the
  Benchmarks section of the navigation under its file name, so a new bench
  shows up without an edit here.
"""

from __future__ import annotations

from pathlib import Path

import typer.main
from mkdocs.structure.files import File

ROOT = Path(__file__).resolve().parents[2]
INCLUDED = {"reference/bus.md": "proto/README.md", "reference/robot-model.md": "sim/README.md"}
# The options every command that joins the bus shares (cli/common.py): listed once.
SHARED_PANEL = "Bus"


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _param_rows(params) -> list[str]:
    rows = []
    for p in params:
        if getattr(p, "hidden", False) or p.name == "help":
            continue
        if p.param_type_name == "argument":
            name = f"`{p.name}`" + ("…" if p.nargs == -1 else "")
        else:
            name = ", ".join(f"`{o}`" for o in [*p.opts, *p.secondary_opts])
        default = p.default if not callable(p.default) else None
        shown = "" if default in (None, "", (), []) or getattr(p, "is_flag", False) and default is False else f"`{default}`"
        env = p.envvar if isinstance(p.envvar, str) else ", ".join(p.envvar or [])
        help_ = (getattr(p, "help", None) or "") + (" (required)" if p.required else "")
        rows.append(f"| {name} | {shown} | {f'`{env}`' if env else ''} | {_cell(help_)} |")
    return rows


def _table(params) -> list[str]:
    rows = _param_rows(params)
    return ["| argument or option | default | environment | what |", "|---|---|---|---|", *rows] if rows else []


def _is_group(cmd) -> bool:
    # typer builds its commands on its own copy of click (typer._click), so
    # they are told apart by what they do, not by click's classes.
    return hasattr(cmd, "list_commands")


def _context(cmd, path: list[str]):
    return cmd.context_class(cmd, info_name=" ".join(path))


def _commands(group, path: list[str]):
    ctx = _context(group, path)
    for name in group.list_commands(ctx):
        cmd = group.get_command(ctx, name)
        if cmd is None or cmd.hidden:
            continue
        yield path + [name], cmd
        if _is_group(cmd):
            yield from _commands(cmd, path + [name])


def cli_reference() -> str:
    from palro_cli.main import app

    root = typer.main.get_command(app)
    out = ["# CLI reference", "",
           "Every `palro` command, generated from the typer app (`cli/`) each time this site is built; "
           "`palro COMMAND --help` prints the same in a terminal.", ""]
    shared = None
    for path, cmd in _commands(root, ["palro"]):
        panel = [p for p in cmd.params if getattr(p, "rich_help_panel", None) == SHARED_PANEL]
        if panel and shared is None:
            shared = panel
    if shared:
        out += ["## Bus options", "",
                "The commands that join the bus also take these (marked *bus options* below):", "",
                *_table(shared), ""]
    for path, cmd in _commands(root, ["palro"]):
        level = "#" * min(len(path), 4)
        out += [f"{level} `{' '.join(path)}`", ""]
        if cmd.help:
            out += [cmd.help.strip().split("\b")[0].strip(), ""]
        ctx = _context(cmd, path)
        out += ["```", " ".join([" ".join(path), *cmd.collect_usage_pieces(ctx)]), "```", ""]
        if _is_group(cmd):
            subs = [n for n in cmd.list_commands(ctx) if not cmd.get_command(ctx, n).hidden]
            out += ["Commands: " + ", ".join(f"`{n}`" for n in subs), ""]
            continue
        own = [p for p in cmd.params if getattr(p, "rich_help_panel", None) != SHARED_PANEL]
        out += _table(own)
        if any(getattr(p, "rich_help_panel", None) == SHARED_PANEL for p in cmd.params):
            out += ["", "And the [bus options](#bus-options)."]
        out.append("")
    return "\n".join(out)


def _paths(nav) -> set[str]:
    out = set()
    for entry in nav:
        value = next(iter(entry.values())) if isinstance(entry, dict) else entry
        out |= _paths(value) if isinstance(value, list) else {value}
    return out


def on_config(config):
    section = next(e for e in config.nav if isinstance(e, dict) and "Benchmarks" in e)["Benchmarks"]
    listed = _paths(config.nav)
    for md in sorted((ROOT / "bench" / "results").glob("*.md")):
        if f"bench/{md.name}" not in listed:
            section.append({md.stem: f"bench/{md.name}"})
    return config


def on_files(files, config):
    files.append(File.generated(config, "reference/cli.md", content=cli_reference()))
    for dest, src in INCLUDED.items():
        files.append(File.generated(config, dest, content=(ROOT / src).read_text()))
    results = ROOT / "bench" / "results"
    for f in sorted(results.glob("*.md")) + sorted(results.glob("*.png")):
        files.append(File.generated(config, f"bench/{f.name}", abs_src_path=str(f)))
    return files
