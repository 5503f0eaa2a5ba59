"""Recognition (Tani's mirror system): infer the PB of an observed motion with
the weights frozen, then name the nearest learned primitive or say "unknown".

Method (docs/rnnpb.md):
- Hypotheses: the K learned PBs plus the PB centre (and cfg.rec_starts random
  points) start at once as one batch; the observed window is the teacher.
- Each hypothesis holds one PB for the whole window (as generation does) and
  descends the one-step prediction error (teacher forced, first
  cfg.rec_burn_in steps left out while the context settles) by Adam on the
  PB internal value u, cfg.rec_iters steps, through train.bptt without
  weight gradients.
- The hypothesis with the lowest error gives the inferred PB; its nearest
  learned PB names the motion. Rejected as "unknown" when the PB is farther
  than calibration["pb_threshold"] from it, or the prediction error exceeds
  calibration["err_threshold"]: a motion the network cannot predict with any
  PB is not one it learned, even if its PB happens to land near one.
- Thresholds come from `calibrate` at training time: recognition is run on
  the training demos and on noisy / time-warped / amplitude-scaled variants of
  them, and each threshold is cfg.rec_margin × the worst value seen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.rnnpb.train import bptt


@dataclass
class Recognition:
    name: str  # a primitive name, or "unknown"
    nearest: str  # nearest learned primitive even when rejected
    confidence: float  # softmax weight of `nearest` over all primitives by PB distance, 0 when unknown
    pb: np.ndarray  # (P,) inferred PB output
    pb_distance: float  # to the nearest learned PB
    error: float  # one-step prediction RMSE (scaled units) with the inferred PB
    distances: dict  # {name: PB distance}


def time_warp(x: np.ndarray, factor: float) -> np.ndarray:
    """Play (T,N) at `factor` × speed (1.2 = 20 % faster, shorter) by linear interpolation."""
    T = len(x)
    src = np.arange(0, T - 1 + 1e-9, factor)
    return np.stack([np.interp(src, np.arange(T), x[:, j]) for j in range(x.shape[1])], 1)


def amplitude(x: np.ndarray, gain: float) -> np.ndarray:
    """Scale the motion's excursion around its start pose by `gain`."""
    return x[0] + gain * (x - x[0])


def variants(x: np.ndarray, rng: np.random.Generator, noise=0.01, warps=(0.85, 1.15), gains=(0.85, 1.15)):
    """The calibration family of a demo (T,N): noisy, time-warped and amplitude-scaled copies."""
    out = [x + rng.normal(0, noise, x.shape)]
    out += [time_warp(x, w) for w in warps]
    out += [amplitude(x, g) for g in gains]
    return out


@torch.no_grad()
def infer_pb(tm, window, iters: int | None = None) -> tuple[np.ndarray, float]:
    """PB output (P,) that best predicts `window` (T,N scaled), and its one-step RMSE."""
    cfg, model = tm.cfg, tm.model
    dt, dev = model.v_i.dtype, model.v_i.device
    X = torch.as_tensor(np.asarray(window, dtype=np.float64), dtype=dt, device=dev)
    if X.ndim != 2 or X.shape[1] != cfg.n_in:
        raise RNNPBError(f"recognize: window must be (T, {cfg.n_in}), got {tuple(X.shape)}")
    T = X.shape[0]
    burn = min(cfg.rec_burn_in, max(0, T - 3))
    if T < 3:
        raise RNNPBError("recognize: window needs at least 3 frames")
    # starting points in u space: the learned PBs (inverse of eq.(1)), the centre, random ones
    pb = tm.pb.to(dev, dt).clamp(1e-4, 1 - 1e-4)
    starts = [torch.logit(pb) / cfg.alpha_pb, torch.zeros(1, cfg.n_pb, dtype=dt, device=dev)]
    if cfg.rec_starts > 0:
        g = torch.Generator().manual_seed(cfg.seed)
        starts.append((torch.randn(cfg.rec_starts, cfg.n_pb, generator=g, dtype=dt) * 0.5).to(dev))
    u = torch.cat(starts)[:, None, :]  # (B,1,P): one PB per hypothesis, constant over time
    B = u.shape[0]
    Xb = X[None].expand(B, T, -1)
    mask = torch.ones(B, T - 1, dtype=dt, device=dev)
    mask[:, :burn] = 0
    r = torch.ones(T - 1, dtype=dt, device=dev)
    m1, m2 = torch.zeros_like(u), torch.zeros_like(u)
    b1, b2, lr = 0.9, 0.999, cfg.rec_lr
    iters = cfg.rec_iters if iters is None else iters
    for i in range(1, iters + 1):  # Adam on u: the scale of ∂L/∂u differs a lot between models
        _, _, _, g_u = bptt(model, Xb, mask, u, r, need_weight_grads=False)
        m1 = b1 * m1 + (1 - b1) * g_u
        m2 = b2 * m2 + (1 - b2) * g_u * g_u
        u = u - lr * (m1 / (1 - b1**i)) / ((m2 / (1 - b2**i)).sqrt() + 1e-12)
    _, sse, _, _ = bptt(model, Xb, mask, u, r, need_weight_grads=False)
    best = int(torch.argmin(sse))
    rmse = math.sqrt(float(sse[best]) / (float(mask[0].sum()) * cfg.n_in))
    return model.pb_output(u[best, 0]).cpu().numpy(), rmse


def recognize(tm, window, raw: bool = False, full_names=None) -> Recognition:
    """Name the motion in `window`.

    window: (T,N) scaled, or raw radians with raw=True (uses tm.scaling); with
    full_names (e.g. PALRO_JOINTS) the model's joints are picked by name out
    of a wider (T, len(full_names)) array first.
    """
    x = np.asarray(window, dtype=np.float64)
    if full_names is not None or raw:
        if tm.scaling is None:
            raise RNNPBError("recognize: this model has no joint scaling; pass scaled data")
        if full_names is not None:
            x = tm.scaling.pick(x, full_names)
        if raw:
            x = tm.scaling.to_net(x)
    pb, err = infer_pb(tm, x)
    learned = tm.pb.cpu().numpy()  # (K,P)
    d = np.linalg.norm(learned - pb[None], axis=1)  # (K,)
    k = int(np.argmin(d))
    cal = tm.calibration
    pb_thr = cal.get("pb_threshold", math.inf)
    err_thr = cal.get("err_threshold", math.inf)
    sigma = cal.get("sigma", 0.1)
    w = np.exp(-(d**2 - d[k] ** 2) / (2 * sigma**2))  # softmax of -d²/2σ², shifted for stability
    conf = float(w[k] / w.sum())
    ok = d[k] <= pb_thr and err <= err_thr
    return Recognition(name=tm.names[k] if ok else "unknown", nearest=tm.names[k], confidence=conf if ok else 0.0,
                       pb=pb, pb_distance=float(d[k]), error=err, distances=dict(zip(tm.names, d.tolist())))


def calibrate(tm, demos, seed: int = 0, noise: float = 0.01) -> dict:
    """Rejection thresholds from the training demos (list of (T_k,N) scaled) and their variants."""
    rng = np.random.default_rng(seed)
    learned = tm.pb.cpu().numpy()
    dists, errs = [], []
    for k, x in enumerate(demos):
        for v in [x] + variants(x, rng, noise=noise):
            pb, err = infer_pb(tm, v)
            dists.append(float(np.linalg.norm(learned[k] - pb)))
            errs.append(err)
    K = len(learned)
    gap = min((np.linalg.norm(learned[i] - learned[j]) for i in range(K) for j in range(i + 1, K)), default=1.0)
    m = tm.cfg.rec_margin
    return {
        "pb_threshold": m * max(dists),
        "err_threshold": m * max(errs),
        "sigma": max(gap / 4, 1e-3),  # softmax width: a PB half-way between two learned ones gets ~0.5
        "cal_noise": noise, "min_pb_gap": float(gap),
        "cal_max_pb_dist": max(dists), "cal_max_err": max(errs),
    }
