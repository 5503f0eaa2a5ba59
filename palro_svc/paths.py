"""Where palro keeps its data: --data-dir, else $PALRO_DATA, else the user's data dir."""

from __future__ import annotations

import os
from pathlib import Path

import platformdirs


def data_dir(override: Path | str | None = None) -> Path:
    if override:
        path = Path(override)
    elif os.environ.get("PALRO_DATA"):
        path = Path(os.environ["PALRO_DATA"])
    else:
        path = Path(platformdirs.user_data_dir("palro", appauthor=False))
    path.mkdir(parents=True, exist_ok=True)
    return path
