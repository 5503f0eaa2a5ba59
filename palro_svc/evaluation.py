"""How well a trained model reproduces its primitives (scaled units).

Shared by `palro figures`, the demo report and the benchmarks: each primitive
is generated from its own start pose with teacher ratio r (eq. (7)) and
compared with its teacher demo, fetched over the bus.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from palro_svc.models_client import LoadedModel, teacher_signal


@dataclass
class Reproduction:
    primitive: str
    r: float
    rmse: float             # scaled units (fraction of each joint's range)
    variance_kept: float    # total var(generated) / var(teacher) over moving joints
    variance_kept_min: float  # the smallest per-joint ratio over moving joints
    generated: np.ndarray   # (T, J) rad
    teacher: np.ndarray     # (T, J) rad


def reproduce(model: LoadedModel, teacher_raw: np.ndarray, prim, r: float) -> Reproduction:
    from palro_svc.rnnpb.generate import variance_kept

    sc = model.net.scaling
    steps = min(prim.steps, len(teacher_raw))
    teacher_raw = teacher_raw[:steps]
    gen = model.generate(np.asarray(prim.pb), teacher_raw[0], steps, r=r, teacher_raw=teacher_raw)
    g, t = sc.to_net(gen), sc.to_net(teacher_raw)
    rmse = float(np.sqrt(np.mean((g[1:] - t[1:]) ** 2)))
    lowest, total = variance_kept(g, t)
    return Reproduction(prim.name, r, rmse, total, lowest, gen, teacher_raw)


def evaluate(session, model: LoadedModel, rs=(0.3, 0.0)) -> dict[str, dict[float, Reproduction]]:
    """{primitive: {r: Reproduction}} for every primitive of the model."""
    out: dict[str, dict[float, Reproduction]] = {}
    for prim in model.info.primitives:
        teacher = teacher_signal(session, model, prim)
        out[prim.name] = {r: reproduce(model, teacher, prim, r) for r in rs}
    return out
