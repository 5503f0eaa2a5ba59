"""`palro view`: the live 3D view in a browser (service.py, drawing in scene.py),
a recorded take on a timeline (take_view.py), and a headless browser for
screenshots (browser.py). Only scene.py and take_view.py import rerun."""

from __future__ import annotations

import socket

DEFAULT_WEB_PORT = 9090
DEFAULT_GRPC_PORT = 9876


def default_host() -> str:
    """The name other machines reach this one by, as far as it knows."""
    return socket.gethostname() or "127.0.0.1"


def view_url(host: str, web_port: int = DEFAULT_WEB_PORT, grpc_port: int = DEFAULT_GRPC_PORT) -> str:
    """The address a browser opens: rerun's web viewer, told where the data is
    (without `?url=` the page shows rerun's welcome screen, not the robot)."""
    return f"http://{host}:{web_port}/?url=rerun%2Bhttp://{host}:{grpc_port}/proxy"
