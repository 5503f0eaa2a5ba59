"""`palro health SERVICE...`: exit 0 while each service's liveliness token is
on the bus, 1 (with one line saying which are missing) otherwise.

Made for container healthchecks (docker-compose.yml): a service is healthy
when it has joined the bus and declared itself alive, which it does only once
it serves requests; the router declares `palro/alive/router`.
"""

from __future__ import annotations

from typing import Annotated

import typer

from palro_cli.common import bus_command, console
from palro_svc import bus as busmod
from palro_svc.bus.keys import RobotKeys, alive_global, check_chunk
from palro_svc.errors import NotFound


@bus_command
def health(
    services: Annotated[list[str], typer.Argument(help="service names: router, " + ", ".join(busmod.SERVICES))],
    timeout: Annotated[float, typer.Option(help="s to wait for the liveliness replies")] = 2.0,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="print nothing when all are alive")] = False,
    *, bus: busmod.BusConfig,
) -> None:
    """Check that services are alive on the bus (exit 1 naming those that are not)."""
    for name in services:
        check_chunk(name, "service name")
    robot = RobotKeys(bus.robot)
    with busmod.open_session(bus) as session:
        # A service is alive either bus-wide (router, trainer) or for this robot.
        alive = set(busmod.alive_keys(session, timeout=timeout))
    missing = [s for s in services if not {alive_global(s), robot.alive(s)} & alive]
    if missing:
        raise NotFound(f"not alive on the bus (robot {bus.robot}): {', '.join(missing)}")
    if not quiet:
        console.print(f"alive: {', '.join(services)}")


def main() -> None:
    """`python -m palro_cli.health_cmds SERVICE...`: the same check without
    importing every other command (a fifth of the CPU of `palro health`),
    since a healthcheck runs it every few seconds in every container."""
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command()(health)
    app()


if __name__ == "__main__":
    main()
