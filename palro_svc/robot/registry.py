"""The robot backends `palro sim --backend` can serve, found by entry point.

A backend in any installed package registers itself in that package's
pyproject.toml, with no edit to palro:

    [project.entry-points."palro.backends"]
    mybot = "mybot.backend:MyBotBackend.from_options"

The value names a callable `(BackendOptions) -> RobotBackend`; it is
imported only when that backend is opened, so a vendor SDK loads only for
the robot that needs it. palro's own emulator and skeleton register the same
way, in palro's pyproject.toml.
"""

from __future__ import annotations

import re
from importlib.metadata import EntryPoint, distributions
from typing import TYPE_CHECKING

from palro_svc.errors import BadRequest, PalroError

if TYPE_CHECKING:  # the backend interface imports numpy and the robot model: not for `palro router`
    from palro_svc.robot.backend import BackendOptions, RobotBackend

GROUP = "palro.backends"


def registered() -> dict[str, EntryPoint]:
    """Backend name -> its entry point, over every installed package."""
    found: dict[str, tuple[str, EntryPoint]] = {}
    # Every distribution, not `entry_points(group=...)`: that one keeps only
    # the first copy of each package on sys.path, and a source tree's stale
    # *.egg-info (run from the checkout) would hide the installed metadata.
    for dist in distributions():
        mine = [ep for ep in dist.entry_points if ep.group == GROUP]
        # The package's name only for the few that register a backend: reading
        # every package's metadata would cost each `palro` start ~70 ms.
        package = re.sub(r"[-_.]+", "-", dist.metadata["Name"] or "").lower() if mine else ""
        for ep in mine:
            seen = found.setdefault(ep.name, (package, ep))
            # Two packages that claim one name would make `--backend` a
            # guess; two copies of one package: the first on sys.path wins.
            if seen[0] != package:
                raise PalroError(f"backend {ep.name!r} is registered twice: by {seen[0]} ({seen[1].value}) "
                                 f"and by {package} ({ep.value}); uninstall one of them")
    return {name: ep for name, (_, ep) in found.items()}


def names() -> list[str]:
    return sorted(registered())


def check(name: str) -> EntryPoint:
    """The entry point of backend `name`; a BadRequest naming the available ones if there is none."""
    available = registered()
    if name not in available:
        raise BadRequest(f"unknown backend {name!r}: use {', '.join(sorted(available)) or '(none installed)'}")
    return available[name]


def open_backend(options: BackendOptions) -> RobotBackend:
    """The backend registered as `options.backend`, built from `options`."""
    from palro_svc.robot.backend import RobotBackend

    ep = check(options.backend)
    try:
        factory = ep.load()
    except (ImportError, AttributeError) as exc:
        raise PalroError(f"backend {options.backend!r} ({ep.value}) could not be loaded: {exc}") from None
    try:
        backend = factory(options)
    except ValueError as exc:  # the backend's word for bad options (e.g. an unknown teach joint)
        raise BadRequest(f"backend {options.backend!r}: {exc}") from None
    if not isinstance(backend, RobotBackend):
        if hasattr(backend, "close"):
            backend.close()
        raise PalroError(f"backend {options.backend!r} ({ep.value}) returned a {type(backend).__name__}, "
                         "not a palro_svc.robot.backend.RobotBackend")
    return backend
