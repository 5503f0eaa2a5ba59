"""The `palro` command: one typer app, one sub-app per command group."""

from __future__ import annotations

import typer

from cli import robot_cmds, services

app = typer.Typer(
    name="palro",
    help="Teach, learn and act for a PALRO-class humanoid over an Eclipse Zenoh bus.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)
app.command("router")(services.router)
app.command("sim")(services.sim)
app.command("status")(robot_cmds.status)
app.add_typer(robot_cmds.robot_app, name="robot")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
