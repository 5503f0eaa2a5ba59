"""`palro secure init|rotate|revoke`: the secure profile's CA, certificates and configs."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from palro_cli.common import cli_errors, console

secure_app = typer.Typer(help="Mutual TLS and access control for the bus.", no_args_is_help=True)


@secure_app.command("init")
@cli_errors
def init(
    directory: Annotated[Path, typer.Argument(help="where to write the CA, the certificates and the configs")],
    robot: Annotated[Optional[list[str]], typer.Option(
        "--robot", help="a robot id (repeatable; default r1): its services get certificates of their own")] = None,
    host: Annotated[Optional[list[str]], typer.Option(
        "--host", help="a name or address clients use to reach the router (repeatable; default localhost); "
        "the first goes into the clients' configs")] = None,
    port: Annotated[int, typer.Option(help="the router's TLS port")] = 7447,
    listen: Annotated[Optional[str], typer.Option(
        help="the router's endpoint (default tls/127.0.0.1:PORT, or tls/0.0.0.0:PORT when a --host is not loopback)")] = None,
    days: Annotated[int, typer.Option(help="certificate validity, days")] = 825,
) -> None:
    """Write a CA, a certificate per role and the zenoh configs of the router and of every role.

    Rerun it to renew the certificates or add a robot: an existing CA is kept.
    """
    from palro_svc.bus import secure

    profile = secure.init(directory, robots=robot, hosts=host, port=port, listen=listen, days=days)
    table = Table(title=f"secure profile in {profile.dir}", expand=False)
    table.add_column("config")
    table.add_column("role")
    table.add_row("router.json5", f"the router: listens on {profile.listen}, mutual TLS, default-deny ACL")
    for rid in profile.roles[1:]:
        table.add_row(f"{rid}.json5", secure.ROLES[rid.split('.')[0]].about)
    console.print(table)
    ca = "kept the existing CA" if profile.reused_ca else "made a new CA"
    console.print(f"{ca} ({profile.dir / 'pki' / 'ca.pem'}; keep pki/ca.key offline). Clients connect to "
                  f"{profile.endpoint}.\nStart the stack: palro up --secure {profile.dir}\n"
                  f"Or one process: palro <command> --zenoh-config {profile.dir}/<role>.json5")


ProfileDir = Annotated[Path, typer.Argument(help="the `palro secure init` folder (it holds the CA key)")]
RoleArg = Annotated[str, typer.Argument(help="the role (`generator`) or its id (`generator.r1`)")]
RobotOpt = Annotated[Optional[str], typer.Option(
    "--robot", help="the robot of a robot-bound role (default: the profile's only robot)")]


def _router_hint(directory: Path) -> str:
    return (f"router.json5 changed: a running `palro router --zenoh-config {directory}/router.json5` "
            f"rereads it now (clients reconnect within seconds); copy it to the router's machine if elsewhere.")


@secure_app.command("rotate")
@cli_errors
def rotate(
    directory: ProfileDir,
    role: RoleArg,
    robot: RobotOpt = None,
    days: Annotated[int, typer.Option(help="certificate validity, days")] = 825,
) -> None:
    """Give one role a new key and certificate; the router then refuses its old one.

    Also lifts a `revoke`. Restart that role's process with its new config; the others go on.
    """
    from palro_svc.bus import secure

    issued = secure.rotate(directory, role, robot=robot, days=days)
    console.print(f"{issued.role_id}: new key and certificate {issued.common_name} (generation "
                  f"{issued.generation}) in {issued.config}; the router refuses the older ones.")
    if issued.role_id != "router":
        console.print(f"Restart the {issued.role_id} process with that file (copy it to its machine if elsewhere).")
    console.print(_router_hint(directory))


@secure_app.command("revoke")
@cli_errors
def revoke(
    directory: ProfileDir,
    role: RoleArg,
    robot: RobotOpt = None,
) -> None:
    """Refuse every key of one role (a stolen laptop, a retired machine) until `rotate` gives it a new one."""
    from palro_svc.bus import secure

    issued = secure.revoke(directory, role, robot=robot)
    console.print(f"{issued.role_id}: revoked; the router admits no key of it until "
                  f"`palro secure rotate {directory} {issued.role_id}`.")
    console.print(_router_hint(directory))
