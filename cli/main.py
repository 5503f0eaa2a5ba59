"""The `palro` command: one typer app, one sub-app per command group."""

from __future__ import annotations

import signal

import typer

from palro_cli import robot_cmds, services
from palro_cli import health_cmds
from palro_cli import act_cmds, takes_cmds, learn_cmds, teach_cmds
from palro_cli import compose_cmds, reward_cmds, secure_cmds
from palro_cli import voice_cmds
from palro_cli import view_cmds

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
app.command("health")(health_cmds.health)
app.command("demo")(services.demo)
app.command("up")(services.up)
app.command("view")(view_cmds.view)
app.add_typer(robot_cmds.robot_app, name="robot")
app.command("recorder")(teach_cmds.recorder)
app.add_typer(teach_cmds.teach_app, name="teach")
app.add_typer(takes_cmds.takes_app, name="takes")
app.command("trainer")(learn_cmds.trainer)
app.command("train")(learn_cmds.train)
app.add_typer(learn_cmds.models_app, name="models")
app.command("figures")(learn_cmds.figures)
app.command("recognize")(learn_cmds.recognize)
app.command("generate")(learn_cmds.generate)
app.command("generator")(act_cmds.generator)
app.command("act")(act_cmds.act)
app.command("coordinator")(compose_cmds.coordinator)
app.command("instructor")(compose_cmds.instructor)
app.add_typer(compose_cmds.compose_app, name="compose")
app.command("reward")(reward_cmds.reward)
app.command("listen")(voice_cmds.listen)
app.command("say")(voice_cmds.say)
app.add_typer(voice_cmds.instruct_app, name="instruct")
app.add_typer(secure_cmds.secure_app, name="secure")


def main() -> None:
    # A job a shell starts in the background (`cmd &` in a script, nohup)
    # inherits SIGINT ignored, and Python then installs no Ctrl-C handler:
    # `palro up` would not stop its stack on SIGINT. Every command stops on
    # SIGINT, however it was started.
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)
    app()


if __name__ == "__main__":
    main()
