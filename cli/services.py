"""`palro router` and `palro sim`: long-running processes."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from palro_cli.common import bus_command
from palro_svc import bus as busmod
from palro_svc.robot import registry
from palro_svc.lifecycle import install_stop_signals, setup_logging, stop_with_parent


@bus_command
def router(*, bus: busmod.BusConfig) -> None:
    """Run a zenoh router (default: listen on tcp/127.0.0.1:7447)."""
    from palro_svc import realtime
    from palro_svc.bus import router as router_svc

    setup_logging("router")
    realtime.apply_env()  # a launcher's priority (docs/realtime.md), before the router's threads start
    router_svc.run(bus, install_stop_signals())


@bus_command
def sim(
    *,
    gui: Annotated[bool, typer.Option("--gui", help="open the PyBullet window")] = False,
    fixed_base: Annotated[bool, typer.Option("--fixed-base", help="pin the torso in the air")] = False,
    physics_hz: Annotated[float, typer.Option(help="physics rate, Hz")] = 240.0,
    state_hz: Annotated[float, typer.Option(help="joint-state publish rate, Hz")] = 100.0,
    speed: Annotated[float, typer.Option(help="simulated seconds per wall second; 0 = unpaced")] = 1.0,
    watchdog: Annotated[float, typer.Option(help="follow mode holds after this many s without targets")] = 0.25,
    initial_mode: Annotated[str, typer.Option("--initial-mode", help="hold, follow or teach")] = "hold",
    duration: Annotated[float, typer.Option(help="stop after this many simulated s (0 = never)")] = 0.0,
    teach_joints: Annotated[str, typer.Option(help="joints made compliant in teach mode, comma separated "
                                              "(default: all with --fixed-base, else head and arms)")] = "",
    backend: Annotated[str, typer.Option(help="the robot backend: " + ", ".join(registry.names()) + " (pybullet "
                                         "is the emulator, skeleton numpy-only ideal servos; any installed "
                                         "package adds its robot under the palro.backends entry point)")
                       ] = "pybullet",
    rt_priority: Annotated[int, typer.Option(help="real-time priority (SCHED_FIFO 1..99) asked for the control "
                                             "loop; 0: none. Refused (no CAP_SYS_NICE), it says so and asks "
                                             "for nice -10 (docs/realtime.md)")] = 20,
    cpus: Annotated[str, typer.Option(help="pin the robot to these CPUs, e.g. 1 or 0-1 (default: any)",
                                      envvar="PALRO_CPUS")] = "",
    backend_option: Annotated[Optional[list[str]], typer.Option(
        "--backend-option", "-O", help="KEY=VALUE for the backend (repeatable), e.g. port=/dev/ttyUSB0, baud=2000000, "
        "joint-map=FILE for dynamixel (docs/hardware.md) [env PALRO_BACKEND_OPTIONS, comma separated]",
        envvar="PALRO_BACKEND_OPTIONS")] = None,
    bus: busmod.BusConfig,
) -> None:
    """Run the PyBullet emulator of the 20-joint humanoid (or another backend) on the bus."""
    from palro_svc.robot import node as robot_node
    from palro_svc.robot import service as sim_service
    from palro_svc.errors import BadRequest

    if initial_mode not in robot_node.MODE_BY_NAME:
        raise BadRequest(f"unknown mode {initial_mode!r}: use hold, follow or teach")
    if speed < 0 or physics_hz <= 0 or state_hz <= 0 or watchdog <= 0:
        raise BadRequest("speed must be >= 0 and the rates and watchdog > 0")
    if not 0 <= rt_priority <= 98:
        raise BadRequest(f"--rt-priority {rt_priority}: 0 (none) or 1..98 (the loop takes one above)")
    setup_logging("sim")
    stop = install_stop_signals()
    node = robot_node.NodeConfig(
        state_rate_hz=state_hz, speed=speed, watchdog_s=watchdog,
        initial_mode=initial_mode, duration_s=duration, service="sim",
        rt_priority=rt_priority, cpus=cpus,
    )
    # The backend checks the names against its own joints (a robot need not be a PALRO).
    joints = [j.strip() for j in teach_joints.split(",") if j.strip()] or None
    settings = _backend_settings(backend_option or [])
    sim_service.run(bus, sim_service.SimConfig(physics_hz, fixed_base, gui, node, joints, backend, settings), stop)


def _backend_settings(items: list[str]) -> dict[str, str]:
    """`--backend-option` KEY=VALUE items (an env value may hold several, comma separated)."""
    from palro_svc.errors import BadRequest

    out: dict[str, str] = {}
    for item in (part for raw in items for part in raw.split(",") if part.strip()):
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise BadRequest(f"--backend-option expects KEY=VALUE, got {item!r}")
        out[key.strip()] = value.strip()
    return out


@bus_command
def demo(
    *,
    out: Annotated[str, typer.Option("--out", help="report folder")] = "demo-report",
    iterations: Annotated[int, typer.Option(help="training iterations (0: the preset's default)")] = 0,
    seconds_per_take: Annotated[float, typer.Option(help="record only this many s of each choreography (0: all)")] = 0.0,
    no_gif: Annotated[bool, typer.Option("--no-gif", help="skip the animated GIF")] = False,
    voice: Annotated[bool, typer.Option("--voice", help="also run Experiment II by synthesised voice "
                                        "(the listener, spoken instructions and good/bad; ~2 min more)")] = False,
    voice_iterations: Annotated[int, typer.Option(help="training iterations of the Experiment II model "
                                                  "(0: the preset's default)")] = 0,
    view: Annotated[bool, typer.Option("--view", help="also serve the live 3D view for a browser (`palro view`; "
                                       "the address is printed)")] = False,
    view_port: Annotated[int, typer.Option(help="with --view: the page's HTTP port", envvar="PALRO_VIEW_PORT")] = 9090,
    view_grpc_port: Annotated[int, typer.Option(help="with --view: the data's gRPC port",
                                                envvar="PALRO_VIEW_GRPC_PORT")] = 9876,
    bus: busmod.BusConfig,
) -> None:
    """The main job: record, train, generate and play the paper's Experiment I, learn the dance by Q-learning;
    with --voice also Experiment II by voice; write a report."""
    import signal
    from pathlib import Path

    from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

    from palro_cli.common import console
    from palro_svc.jobs import demo as demo_svc

    def _term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)
    stop_with_parent()
    cfg = demo_svc.DemoConfig(out=Path(out), connect=bus.connect or None, zenoh_config=bus.config_file,
                              robot=bus.robot, iterations=iterations,
                              seconds_per_take=seconds_per_take, gif=not no_gif, voice=voice,
                              voice_iterations=voice_iterations, view=view, view_port=view_port,
                              view_grpc_port=view_grpc_port)
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed}/{task.total}"),
                  TextColumn("{task.fields[rmse]}"), TimeRemainingColumn(), console=console,
                  transient=True) as progress:
        task = None

        def on_train(st):
            nonlocal task
            if task is None:
                task = progress.add_task("training RNNPB", total=st.iterations or None, rmse="")
            progress.update(task, completed=st.iteration, total=st.iterations or None,
                            rmse=f"rmse {st.rmse:.4f}" if st.rmse else "")

        report = demo_svc.run(cfg, say=lambda line: progress.console.print(f"[green]✓[/] {line}"),
                              on_train_progress=on_train)
    console.print(_summary_table(report))
    console.print(f"report in {report}/ (summary.md has the same table)")


def _summary_table(report):
    import json

    from rich.table import Table

    from palro_svc.robot.posture import upright_word

    summary = json.loads((report / "summary.json").read_text())
    facts = summary["facts"]
    table = Table(title=f"palro demo — model {summary['model']}",
                  caption=f"var / phase: the network's rollout at r = 0.3 and r = 0 against the take, on the joints "
                          f"that move: least variance kept (var, target 0.8-1.25) and least phase correlation (ph, target "
                          f">= 0.9); trk: tracking RMSE on the robot (rad); up: stayed upright. Dance: "
                          f"{upright_word(facts.get('dance_upright'))}, "
                          f"tracking {facts.get('dance_tracking_rmse', float('nan')):.3f} rad. "
                          f"{facts.get('wall_s', 0):.0f} s.")
    table.add_column("#", no_wrap=True)
    table.add_column("primitive", no_wrap=True, max_width=14, overflow="ellipsis")
    for col in ("var.3", "ph.3", "var0", "ph0", "trk.3", "trk0", "up"):
        table.add_column(col, justify="right", no_wrap=True)

    def f(row, key, fmt="{:.3f}"):
        return fmt.format(row[key]) if row.get(key) is not None else "—"

    for i, row in enumerate(summary["rows"], 1):
        table.add_row(str(i), row["primitive"], f(row, "var_min_r0.3", "{:.2f}"), f(row, "phase_min_r0.3", "{:.2f}"),
                      f(row, "var_min_r0", "{:.2f}"), f(row, "phase_min_r0", "{:.2f}"), f(row, "track_r0.3"),
                      f(row, "track_r0"), upright_word(row.get("upright"), "yes", "[red]no[/]", "unknown"))
    return table


@bus_command
def up(
    *,
    port: Annotated[Optional[int], typer.Option(
        help="the router's port on 127.0.0.1 (default 7447, or the secure profile's)")] = None,
    services: Annotated[str, typer.Option(help="services to start, comma separated")] = "sim,recorder,trainer,generator",
    secure: Annotated[Optional[Path], typer.Option(
        "--secure", help="a `palro secure init` folder: mutual TLS, access control, a certificate per service")] = None,
    bus: busmod.BusConfig,
) -> None:
    """Run a whole local stack in this terminal: a router and the services, until Ctrl-C."""
    import time

    from palro_cli.common import console
    from palro_svc.errors import BadRequest
    from palro_svc.jobs.stack import LocalStack
    from palro_svc.paths import data_dir

    import signal

    def _term(signum, frame):
        raise KeyboardInterrupt

    signal.signal(signal.SIGTERM, _term)  # SIGTERM stops the stack as Ctrl-C does
    stop_with_parent()
    names = [s.strip() for s in services.split(",") if s.strip()]
    # What a stack runs (bus.SERVICES), and the live view beside it.
    known = [busmod.SERVICES[s].cli for s in busmod.stack_services()] + [busmod.SERVICES["viewer"].cli]
    unknown = [n for n in names if n not in known]
    if unknown:
        raise BadRequest(f"unknown service(s): {', '.join(unknown)} (one of {', '.join(known)})")
    logs = data_dir() / "logs"
    with LocalStack(logs, router_port=port or (None if secure else 7447), secure_dir=secure) as stack:
        for name in names:
            stack.start(name, "--robot", bus.robot)
        with busmod.open_session(stack.bus_config) as session:
            stack.wait_alive(session, names)
        console.print(f"palro stack up on {stack.endpoint}: router, {', '.join(names)} (logs in {logs}); Ctrl-C stops it")
        from palro_svc.viewer import default_host, view_url

        console.print(f"watch it live: open {view_url(default_host())}" if "view" in names else
                      "watch it live: add view to --services, or run `palro view`", highlight=False, soft_wrap=True)
        # How the other commands find this router (they default to port 7447):
        console.print("in another terminal, before other palro commands:", highlight=False)
        console.print(f"export PALRO_CONNECT={stack.endpoint}", highlight=False, soft_wrap=True)
        if secure:  # the operator's certificate; another role's file for a narrower one
            console.print(f"export PALRO_ZENOH_CONFIG={stack.bus_config.config_file.resolve()}", highlight=False,
                          soft_wrap=True)
        try:
            while all(p.poll() is None for _, p in stack.procs):
                time.sleep(0.5)
            dead = [n for n, p in stack.procs if p.poll() is not None]
            raise BadRequest(f"{', '.join(dead)} exited (see {logs})")
        except KeyboardInterrupt:
            console.print("stopping")
