"""The `palro` command: one typer app, one sub-app per command group.

`palro X ...` imports only the module that defines X. Every service of a
stack, and every test, starts a fresh `palro ...` process, and the command
modules between them import numpy, rich's live display, the robot model and
more: importing all of them cost each start ~0.8 s of CPU, against ~0.25 s
for one (measured; docs/contributing.md). `palro`, `palro --help` and a
mistyped command still see every command (the help lists them all, and
click's "did you mean" needs every name).
"""

from __future__ import annotations

import importlib
import signal
import sys

import typer

HELP = "Teach, learn and act for a PALRO-class humanoid over an Eclipse Zenoh bus."

# Command name -> (module in palro_cli, attribute, "command" or "group"), in the order of `palro --help`.
COMMANDS: dict[str, tuple[str, str, str]] = {
    "router": ("services", "router", "command"),
    "sim": ("services", "sim", "command"),
    "status": ("robot_cmds", "status", "command"),
    "health": ("health_cmds", "health", "command"),
    "demo": ("services", "demo", "command"),
    "up": ("services", "up", "command"),
    "view": ("view_cmds", "view", "command"),
    "robot": ("robot_cmds", "robot_app", "group"),
    "recorder": ("teach_cmds", "recorder", "command"),
    "teach": ("teach_cmds", "teach_app", "group"),
    "takes": ("takes_cmds", "takes_app", "group"),
    "trainer": ("learn_cmds", "trainer", "command"),
    "train": ("learn_cmds", "train", "command"),
    "models": ("learn_cmds", "models_app", "group"),
    "figures": ("learn_cmds", "figures", "command"),
    "recognize": ("learn_cmds", "recognize", "command"),
    "generate": ("learn_cmds", "generate", "command"),
    "generator": ("act_cmds", "generator", "command"),
    "act": ("act_cmds", "act", "command"),
    "coordinator": ("compose_cmds", "coordinator", "command"),
    "instructor": ("compose_cmds", "instructor", "command"),
    "compose": ("compose_cmds", "compose_app", "group"),
    "reward": ("reward_cmds", "reward", "command"),
    "listen": ("voice_cmds", "listen", "command"),
    "say": ("voice_cmds", "say", "command"),
    "instruct": ("voice_cmds", "instruct_app", "group"),
    "secure": ("secure_cmds", "secure_app", "group"),
}


def build_app(only: str | None = None) -> typer.Typer:
    """The typer app with every command, or with command `only` alone."""
    app = typer.Typer(name="palro", help=HELP, no_args_is_help=True, pretty_exceptions_enable=False,
                      add_completion=False)

    # A callback makes the app a group even with one command registered:
    # typer runs a lone command as the app itself, and `palro router ...`
    # would read "router" as an argument.
    @app.callback()
    def _palro() -> None:
        pass

    _palro.__doc__ = HELP
    for name, (module, attr, kind) in COMMANDS.items():
        if only is not None and name != only:
            continue
        obj = getattr(importlib.import_module(f"palro_cli.{module}"), attr)
        if kind == "group":
            app.add_typer(obj, name=name)
        else:
            app.command(name)(obj)
    return app


def __getattr__(name: str):
    # `from palro_cli.main import app`: the whole app (the docs' CLI reference, tests).
    if name == "app":
        return build_app()
    raise AttributeError(name)


def main() -> None:
    # A job a shell starts in the background (`cmd &` in a script, nohup)
    # inherits SIGINT ignored, and Python then installs no Ctrl-C handler:
    # `palro up` would not stop its stack on SIGINT. Every command stops on
    # SIGINT, however it was started.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    first = sys.argv[1] if len(sys.argv) > 1 else None
    build_app(first if first in COMMANDS else None)()


if __name__ == "__main__":
    main()
