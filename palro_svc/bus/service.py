"""One way to be a service: say what it is, the runner does the rest.

A service is one entry of `SERVICES` (bus/registry.py: its name, whether it is one per robot,
whether `palro up` starts it) and a `setup(ctx)` that declares, through the
context, what it serves, subscribes to and publishes, and starts its own
threads. `run_service` then:

1. opens the session, waiting for the router if it is not up yet (saying so);
2. runs `setup`, each declaration checked against the service's role in the
   secure profile (bus/secure.ROLES), so the access control list and the
   code cannot drift apart: a key the role does not allow fails at start;
3. declares the liveliness token last, so "alive" means "answers";
4. runs the body `setup` returned (or waits for stop);
5. closes in reverse order however the body ends: the token first (nobody
   is sent to a service that is going), then the declarations, then the
   threads are joined (contextlib.ExitStack, as zenoh-python's examples
   nest their `with` blocks).

From the same entry come the liveliness name, the role, `palro up`'s and
the demo's service lists, `palro health`'s default list and the hint in
`bus.call`'s "is `palro X` running?".
"""

from __future__ import annotations

import contextlib
import logging
import threading
from typing import Callable

import zenoh

from palro_svc.bus import codec, pubsub, query, secure, session as sessionmod
from palro_svc.bus.keys import ROOT, RobotKeys
from palro_svc.bus.registry import SERVICES, ServiceSpec, running_hint, stack_services  # noqa: F401  (re-exported)

log = logging.getLogger("palro.service")


def _allowed(patterns: tuple[str, ...], robot: str) -> list[zenoh.KeyExpr]:
    return [zenoh.KeyExpr(f"{ROOT}/{p.replace('{r}', robot)}") for p in patterns]


class ServiceContext:
    """What a service's setup declares things through. Everything declared
    here is closed by the runner, in reverse order."""

    def __init__(self, spec: ServiceSpec, session: zenoh.Session, robot: str, stop: threading.Event,
                 exits: contextlib.ExitStack, refusals: codec.Refusals):
        self.spec, self.session, self.robot, self.stop = spec, session, robot, stop
        self.keys = RobotKeys(robot)
        self.refusals = refusals
        self._exits = exits
        self._role = secure.ROLES.get(spec.name)
        self._threads: list[threading.Thread] = []

    def _check(self, kind: str, key: str) -> None:
        """A key the role may not use would be dropped by the router in the
        secure profile: refuse it here, in every profile, at start."""
        if self._role is None or self._role.everything:
            return
        ke = zenoh.KeyExpr(key)
        if not any(a.includes(ke) for a in _allowed(getattr(self._role, kind), self.robot)):
            raise RuntimeError(f"service {self.spec.name!r} declares {kind} on {key}, which its role in "
                               f"palro_svc/bus/secure.py does not allow")

    def serve(self, key: str, request_type, handler, worker: bool = False) -> query.Served:
        self._check("serve", key)
        served = query.serve(self.session, key, request_type, handler, self.refusals, worker)
        self._exits.callback(served.undeclare)
        return served

    def subscribe(self, key: str, msg_type, callback):
        self._check("subscribe", key)
        sub = pubsub.subscribe(self.session, key, msg_type, callback, self.refusals)
        self._exits.callback(sub.undeclare)
        return sub

    def publisher(self, key: str, msg_type, qos: codec.QoS) -> pubsub.TypedPublisher:
        self._check("publish", key)
        pub = pubsub.publisher(self.session, key, msg_type, qos)
        self._exits.callback(pub.undeclare)
        return pub

    def watch_alive(self, pattern: str, on_change):
        sub = sessionmod.watch_alive(self.session, pattern, on_change)
        self._exits.callback(sub.undeclare)
        return sub

    def thread(self, target: Callable, *args, name: str, join_s: float = 10.0) -> threading.Thread:
        """A daemon thread started now and joined on the way out (after stop
        is set and the declarations are closed)."""
        t = threading.Thread(target=target, args=args, name=name, daemon=True)
        t.start()
        self._threads.append(t)
        self._exits.callback(t.join, join_s)
        return t

    def on_close(self, fn: Callable[[], object]) -> None:
        """Run `fn` on the way out, before what was declared before it closes."""
        self._exits.callback(fn)


Body = Callable[[threading.Event], None]


def run_service(name: str, bus_config: sessionmod.BusConfig, setup: Callable[[ServiceContext], Body | None],
                stop: threading.Event, wait_for_router: bool = True) -> None:
    """Run service `name` (an entry of SERVICES) until `stop` is set.

    `wait_for_router=False`: fail at once (BusError) when no router answers,
    for a run that has work to do without the bus (the listener on files)."""
    spec = SERVICES[name]
    svc_log = logging.getLogger(f"palro.{name}")
    refusals = codec.Refusals(svc_log)
    up = False
    with sessionmod.open_session(bus_config, wait=stop if wait_for_router else None, log=svc_log) as session, contextlib.ExitStack() as exits:
        if session is None:  # stopped while it waited for the router
            return
        try:
            ctx = ServiceContext(spec, session, bus_config.robot, stop, exits, refusals)
            body = setup(ctx)
            if stop.is_set():  # stopped while it set up (waited for what it needs): it never comes up
                return
            token = sessionmod.declare_alive(session, spec.alive_key(bus_config.robot))
            exits.callback(token.undeclare)
            up = True
            svc_log.info("%s up%s", name, f" for robot {bus_config.robot}" if spec.robot_bound else "")
            if body is not None:
                body(stop)
            else:
                stop.wait()
        finally:
            # Before the ExitStack unwinds, whichever way we got here (a
            # failed setup too): the service's threads see it and end.
            stop.set()
            if up:  # a setup that failed says why itself (one line at the CLI), nothing more
                svc_log.info("%s stopping (%d refused messages)", name, refusals.total)
