"""Generation from a PB vector, eq.(7):  x(t) = (1-r)·x(t-1) + r·x^d(t-1).

Index reading (docs/rnnpb.md): the network's output at step t-1 is its
prediction of the pose at t, and x^d is the take's pose at the same time t,
so input(t) = (1-r)·y(t-1) + r·x_d(t). r = 0 is closed loop: the network
runs on its own output from the start pose alone. The PB output is held
constant over the whole run (the primitive's PB vector).
"""

from __future__ import annotations

import numpy as np
import torch

from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.rnnpb.model import RNNPB


@torch.no_grad()
def generate(model: RNNPB, pb, start, steps: int, r: float = 0.0, teacher=None) -> np.ndarray:
    """Roll the network out.

    pb (P,) or (K,P) PB output vector(s) in (0,1); start (N,) or (K,N) scaled
    start pose; steps = number of frames returned, start included; r the
    teacher ratio (needs teacher (T,N) or (K,T,N) with T >= steps when r > 0).
    Returns (steps, N) or (K, steps, N) scaled poses, frame 0 = start.
    """
    cfg = model.cfg
    p0 = next(model.parameters())  # either cell: dtype and device of its weights
    dt, dev = p0.dtype, p0.device
    pb_t = torch.as_tensor(np.asarray(pb, dtype=np.float64), dtype=dt, device=dev)
    st = torch.as_tensor(np.asarray(start, dtype=np.float64), dtype=dt, device=dev)
    single = st.ndim == 1
    pb_t, st = pb_t.reshape(-1, cfg.n_pb), st.reshape(-1, cfg.n_in)  # (K,P), (K,N)
    if pb_t.shape[0] != st.shape[0]:
        raise RNNPBError(f"generate: {pb_t.shape[0]} PB vectors for {st.shape[0]} start poses")
    if steps < 1:
        raise RNNPBError("generate: steps must be >= 1")
    if r > 0:
        if teacher is None:
            raise RNNPBError("generate: r > 0 needs the teacher sequence")
        td = torch.as_tensor(np.asarray(teacher, dtype=np.float64), dtype=dt, device=dev).reshape(st.shape[0], -1, cfg.n_in)
        if td.shape[1] < steps:
            raise RNNPBError(f"generate: teacher has {td.shape[1]} frames, need {steps}")
    K = st.shape[0]
    c = model.initial_context(K)
    out = [st]
    x = st
    for t in range(steps - 1):
        y, c = model.step(x, pb_t, c)  # y (K,N): the pose at t+1
        out.append(y)
        x = y if r == 0 else (1 - r) * y + r * td[:, t + 1]  # eq.(7), input for the next step
    res = torch.stack(out, 1).cpu().numpy()  # (K,steps,N)
    return res[0] if single else res


def rollout_rmse(model: RNNPB, pb, take, r: float = 0.0) -> float:
    """RMSE (scaled units) of a generation from the take's start pose against the take (T,N)."""
    take = np.asarray(take, dtype=np.float64)
    gen = generate(model, pb, take[0], len(take), r=r, teacher=take)
    return float(np.sqrt(np.mean((gen[1:] - take[1:]) ** 2)))


def variance_kept(gen, take, min_std: float = 0.01) -> tuple[float, float]:
    """Per-joint var(gen)/var(take) over the joints that move in the take (std > min_std).

    Returns (min over moving joints, total: Σ var(gen) / Σ var(take)). A
    collapse into a static pose drives both toward 0.
    """
    gen, take = np.asarray(gen), np.asarray(take)
    vd, vg = take.var(0), gen.var(0)
    moving = take.std(0) > min_std
    if not moving.any():
        return 1.0, 1.0
    return float((vg[moving] / vd[moving]).min()), float(vg[moving].sum() / vd[moving].sum())
