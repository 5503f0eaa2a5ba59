"""What every palro command shares: bus options and the error boundary.

`@bus_command` adds --connect/--listen/--mode/--zenoh-config/--robot (with
PALRO_* environment defaults) to a command and passes a `BusConfig` as its
`bus` argument; `@cli_errors` turns a domain error (PalroError) into one red
line on stderr and exit code 1 — a user never sees a traceback for an
expected error. Anything else is a bug and keeps its traceback, and
`PALRO_DEBUG=1` shows the traceback of a domain error too.
"""

from __future__ import annotations

import functools
import inspect
import os
import typing
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console

from palro_svc.bus import BusConfig
from palro_svc.errors import PalroError

console = Console()
err_console = Console(stderr=True)


def write_output(path: Path, data: bytes) -> None:
    """Write a file the user named: its folder must exist (never created), and
    a failure is one line naming the file."""
    from palro_svc.errors import BadRequest
    from palro_svc.store_io import atomic_write_bytes

    path = Path(path)
    if not path.parent.is_dir():
        raise BadRequest(f"{path.parent}: no such directory (create it first)")
    try:
        atomic_write_bytes(path, data)
    except OSError as exc:
        raise BadRequest(f"cannot write {path}: {exc.strerror or exc}") from None


def fail(message: str, code: int = 1) -> "typer.Exit":
    err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
    return typer.Exit(code)


def cli_errors(fn):
    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except PalroError as exc:
            # Only domain errors are expected; a ValueError or OSError that
            # reaches here is a bug to be seen, not a line to be read.
            if os.environ.get("PALRO_DEBUG") == "1":
                raise
            raise fail(str(exc)) from None
        except KeyboardInterrupt:
            err_console.print("interrupted")
            raise typer.Exit(130) from None

    return wrapper


_BUS_PARAMS = [
    inspect.Parameter(
        "bus_connect", inspect.Parameter.KEYWORD_ONLY, default=None,
        annotation=Annotated[Optional[list[str]], typer.Option(
            "--connect", "-e", help="zenoh endpoint to connect to (repeatable), e.g. tcp/127.0.0.1:7447 "
            "(env PALRO_CONNECT, comma separated; default tcp/127.0.0.1:7447 in client mode)",
            rich_help_panel="Bus")],
    ),
    inspect.Parameter(
        "bus_listen", inspect.Parameter.KEYWORD_ONLY, default=None,
        annotation=Annotated[Optional[list[str]], typer.Option(
            "--listen", "-l", help="zenoh endpoint to listen on (repeatable) [env PALRO_LISTEN]",
            rich_help_panel="Bus")],
    ),
    inspect.Parameter(
        "bus_mode", inspect.Parameter.KEYWORD_ONLY, default=None,
        annotation=Annotated[Optional[str], typer.Option(
            "--mode", help="zenoh mode: client, peer or router [env PALRO_MODE; default client]",
            rich_help_panel="Bus")],
    ),
    inspect.Parameter(
        "bus_zenoh_config", inspect.Parameter.KEYWORD_ONLY, default=None,
        annotation=Annotated[Optional[Path], typer.Option(
            "--zenoh-config", help="a zenoh JSON5 config file (TLS, authentication, access control) "
            "(env PALRO_ZENOH_CONFIG)", rich_help_panel="Bus")],
    ),
    inspect.Parameter(
        "bus_robot", inspect.Parameter.KEYWORD_ONLY, default=None,
        annotation=Annotated[Optional[str], typer.Option(
            "--robot", help="robot id (env PALRO_ROBOT; default r1)", rich_help_panel="Bus")],
    ),
]


def bus_command(fn):
    """Give a command the bus options and a `bus: BusConfig` argument."""
    # Resolve string annotations against the command's own module: typer
    # reads the wrapper's annotations, which live in this module.
    hints = typing.get_type_hints(fn, include_extras=True)
    sig = inspect.signature(fn)
    own = [p.replace(annotation=hints.get(name, p.annotation))
           for name, p in sig.parameters.items() if name != "bus"]
    # Keyword-only parameters must follow the others in a signature.
    positional = [p for p in own if p.kind != inspect.Parameter.KEYWORD_ONLY]
    keyword = [p for p in own if p.kind == inspect.Parameter.KEYWORD_ONLY]

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from palro_svc.bus.keys import check_chunk

        robot = kwargs.pop("bus_robot")
        cfg = BusConfig.from_env(
            connect=kwargs.pop("bus_connect"),
            listen=kwargs.pop("bus_listen"),
            mode=kwargs.pop("bus_mode"),
            config_file=kwargs.pop("bus_zenoh_config"),
            robot=check_chunk(robot) if robot else None,
        )
        check_chunk(cfg.robot)
        return fn(*args, bus=cfg, **kwargs)

    params = positional + keyword + _BUS_PARAMS
    wrapper.__signature__ = sig.replace(parameters=params, return_annotation=None)
    wrapper.__annotations__ = {p.name: p.annotation for p in params}
    return cli_errors(wrapper)


