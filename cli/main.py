"""The `palro` command: one typer app, one sub-app per command group."""

from __future__ import annotations

import typer

from cli import robot_cmds, services
from cli import act_cmds, demos_cmds, learn_cmds, teach_cmds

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
app.command("demo")(services.demo)
app.command("up")(services.up)
app.add_typer(robot_cmds.robot_app, name="robot")
app.command("recorder")(teach_cmds.recorder)
app.add_typer(teach_cmds.teach_app, name="teach")
app.add_typer(demos_cmds.demos_app, name="demos")
app.command("trainer")(learn_cmds.trainer)
app.command("train")(learn_cmds.train)
app.add_typer(learn_cmds.models_app, name="models")
app.command("figures")(learn_cmds.figures)
app.command("recognize")(learn_cmds.recognize)
app.command("generator")(act_cmds.generator)
app.command("act")(act_cmds.act)


def main() -> None:
    app()


if __name__ == "__main__":
    main()
