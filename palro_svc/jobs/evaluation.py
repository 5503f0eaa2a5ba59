"""How well a trained model reproduces its primitives: fidelity first (rnnpb/fidelity.py).

Shared by `palro figures`, the demo report and the benchmarks: each primitive
is generated from its own start pose with teacher ratio r (eq. (7)) and
compared with its teacher take, fetched over the bus.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from palro_svc.errors import BadRequest
from palro_svc.rnnpb.fidelity import Fidelity, fidelity
from palro_svc.trainer.models import LoadedModel, teacher_signal


@dataclass
class Reproduction:
    primitive: str
    r: float
    rmse: float             # scaled units (fraction of each joint's range)
    variance_kept: float    # total var(generated) / var(teacher) over moving joints
    variance_kept_min: float  # the smallest per-joint ratio over moving joints
    generated: np.ndarray   # (T, J) rad
    teacher: np.ndarray     # (T, J) rad
    fidelity: Fidelity | None = None  # moving joints only: variance kept, phase, frequency, RMSE in rad (headline)


def reproduce(model: LoadedModel, teacher_raw: np.ndarray, prim, r: float) -> Reproduction:
    from palro_svc.rnnpb.generate import variance_kept

    sc = model.net.scaling
    steps = min(prim.steps, len(teacher_raw))
    teacher_raw = teacher_raw[:steps]
    gen = model.generate(np.asarray(prim.pb), teacher_raw[0], steps, r=r, teacher_raw=teacher_raw)
    g, t = sc.to_net(gen), sc.to_net(teacher_raw)
    rmse = float(np.sqrt(np.mean((g[1:] - t[1:]) ** 2)))
    lowest, total = variance_kept(g, t)
    fid = fidelity(gen, teacher_raw, model.joint_names, sc.lower, sc.upper, step_s=model.step_s, primitive=prim.name,
                   r=r)
    return Reproduction(prim.name, r, rmse, total, lowest, gen, teacher_raw, fid)


def evaluate(session, model: LoadedModel, rs=(0.3, 0.0)) -> dict[str, dict[float, Reproduction]]:
    """{primitive: {r: Reproduction}} for every primitive of the model."""
    out: dict[str, dict[float, Reproduction]] = {}
    for prim in model.info.primitives:
        teacher = teacher_signal(session, model, prim)
        out[prim.name] = {r: reproduce(model, teacher, prim, r) for r in rs}
    return out


def generate_take(session, model: LoadedModel, primitive: str, r: float = 0.0, steps: int = 0,
                  from_take: str = "") -> tuple[np.ndarray, np.ndarray, list[str]]:
    """The network's own rollout of a primitive as a take: (times s (T,), positions rad (T, J), joint names).

    Starts from the first frame of `from_take` (default: the primitive's own take), which is
    also the teacher x_d of eq. (7) when r > 0. Joints the model does not drive hold that
    take's first frame, so the result has every joint of the robot, as a take CSV needs.
    """
    from palro_svc.bus.keys import DEFAULT_ROBOT
    from palro_svc.recorder.client import TakesClient
    from palro_svc.rnnpb.data import resample

    prim = model.primitive(primitive)
    if not 0.0 <= r <= 1.0:
        raise BadRequest(f"--r must be within [0, 1], not {r}")
    take = TakesClient(session, model.info.robot or DEFAULT_ROBOT, timeout=15.0).get(from_take or prim.take)
    names = list(take.joint_names)
    missing = [n for n in model.joint_names if n not in names]
    if missing:
        raise BadRequest(f"take {from_take or prim.take!r} has no joint(s) {', '.join(missing)} the model drives")
    full = resample(take.stamps_ns.astype(np.int64), take.positions, model.step_s)  # (T, all joints)
    cols = [names.index(n) for n in model.joint_names]
    teacher = full[:, cols]
    steps = steps or (prim.steps if not from_take else len(teacher))
    if steps < 2:
        raise BadRequest(f"--steps must be at least 2, not {steps}")
    if r > 0 and steps > len(teacher):
        raise BadRequest(f"r = {r:g} mixes in the take, which has {len(teacher)} steps; ask for at most that many")
    gen = model.generate(np.asarray(prim.pb), teacher[0], steps, r=r, teacher_raw=teacher[:steps] if r > 0 else None)
    out = np.tile(full[0], (steps, 1))
    out[:, cols] = gen
    return np.arange(steps) * model.step_s, out, names
