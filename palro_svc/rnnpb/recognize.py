"""Recognition (Tani's mirror system): infer the PB of an observed motion with
the weights frozen, then name the nearest learned primitive or say "unknown".

Method (docs/rnnpb.md):
- Hypotheses: the K learned PBs plus the PB centre (and cfg.rec_starts random
  points) start at once as one batch; the observed window is the teacher.
- Each hypothesis holds one PB for the whole window (as generation does) and
  descends the one-step prediction error (teacher forced, first
  cfg.rec_burn_in steps left out while the context settles) by Adam on the
  PB internal value u, cfg.rec_iters steps, through bptt.bptt without
  weight gradients.
- The hypothesis with the lowest error gives the inferred PB; its nearest
  learned PB names the motion. Rejected as "unknown" when the PB is farther
  than calibration["pb_threshold"] from it, or the prediction error exceeds
  calibration["err_threshold"]: a motion the network cannot predict with any
  PB is not one it learned, even if its PB happens to land near one.
- Thresholds come from `calibrate` at training time: recognition is run on
  the training takes and on noisy / time-warped / amplitude-scaled variants of
  them, and each threshold is cfg.rec_margin × the worst value seen.
- The GRU cell (the default) needs no PB search: the K learned PBs score the window
  replayed at REC_SPEEDS in one batched pass (_score_learned), which recognize runs pruned
  exactly (_score_pruned, prune.py: the same answer, candidates that cannot matter dropped
  as soon as a bound shows it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.rnnpb.bptt import bptt
from palro_svc.rnnpb import gru, prune


@dataclass
class Recognition:
    name: str  # a primitive name, or "unknown"
    nearest: str  # nearest learned primitive even when rejected
    confidence: float  # softmax weight of `nearest` over all primitives by PB distance, 0 when unknown
    pb: np.ndarray  # (P,) inferred PB output
    pb_distance: float  # to the nearest learned PB
    error: float  # one-step prediction RMSE (scaled units) with the inferred PB
    distances: dict  # {name: PB distance}
    motion_mismatch: float = float("nan")  # motion_mismatch() against the named primitive's take
    speed: float = 1.0  # gru: the replay speed (REC_SPEEDS) at which the named PB predicted the window best
    hold_ratio: float = float("nan")  # gru: that error's SSE over the SSE of "the pose stays as it is"


def time_warp(x: np.ndarray, factor: float) -> np.ndarray:
    """Play (T,N) at `factor` × speed (1.2 = 20 % faster, shorter) by linear interpolation."""
    T = len(x)
    src = np.arange(0, T - 1 + 1e-9, factor)
    return np.stack([np.interp(src, np.arange(T), x[:, j]) for j in range(x.shape[1])], 1)


def amplitude(x: np.ndarray, gain: float) -> np.ndarray:
    """Scale the motion's excursion around its start pose by `gain`."""
    return x[0] + gain * (x - x[0])


def variants(x: np.ndarray, rng: np.random.Generator, noise=0.01, warps=(0.85, 1.15), gains=(0.85, 1.15)):
    """The calibration family of a take (T,N): noisy, time-warped and amplitude-scaled copies."""
    out = [x + rng.normal(0, noise, x.shape)]
    out += [time_warp(x, w) for w in warps]
    out += [amplitude(x, g) for g in gains]
    return out


# Teacher ratio of eq. (7) while scoring PB hypotheses (1 = the one-step error). Measured on
# TEST6 (docs/rnnpb.md): 0.3 and 0.6 name the variants and reject strangers exactly as 1 does,
# so the one-step error stays, as for the Elman cell. The pruned scoring (_score_pruned) runs the
# window in chunks, which continue exactly only at r = 1.
REC_R = 1.0

# Speeds at which a window is replayed (time_warp factors) before the learned PBs score it: the
# inverses of a take shown 15 % slower, 7.5 % slower, as taught, 7.5 % and 15 % faster. Why
# (issue 28): a time-warped oscillation is predicted one step ahead best by whichever primitive
# extrapolates smooth motion best (one catch-all primitive named most warped copies at K = 16-32);
# replayed at its own speed, the window is the take again and its own PB predicts it best.
REC_SPEEDS = (1 / 1.15, 1 / 1.075, 1.0, 1 / 0.925, 1 / 0.85)


def _scoring_model(tm, dtype=torch.float32):
    """The network in float32 for scoring (issue 28: half the cost of the float64 gemms; recognition
    only ranks errors, which float32 keeps: checked against float64 in tests/test_recognize_fast.py).
    Made once per trained model and kept on it."""
    if dtype == next(tm.model.parameters()).dtype:
        return tm.model
    m = getattr(tm, "_score_model", None)
    if m is None or m[0] is not tm.model or m[1] != dtype:
        f32 = gru.GRUPB(tm.cfg).to(dtype)
        f32.load_state_dict({k: v.detach().to(dtype) for k, v in tm.model.state_dict().items()})
        m = (tm.model, dtype, f32)
        tm._score_model = m
    return m[2]


def _replayed(x: np.ndarray, speeds) -> tuple[np.ndarray, np.ndarray]:
    """The window x (T,N) replayed at each speed, zero-padded at the end: (V,Tmax,N) and the
    number of real frames of each (V,)."""
    ws = [x if s == 1.0 else time_warp(x, s) for s in speeds]
    T = max(len(w) for w in ws)
    out = np.zeros((len(ws), T, x.shape[1]))
    for i, w in enumerate(ws):
        out[i, : len(w)] = w
        out[i, len(w):] = w[-1]  # held last pose: causal network, masked steps, never scored
    return out, np.array([len(w) for w in ws])


@torch.no_grad()
def _score_learned(tm, x: np.ndarray, burn: int, speeds=REC_SPEEDS, dtype=torch.float32) -> tuple[np.ndarray, np.ndarray]:
    """Mean one-step squared error per predicted step (summed over joints) of every learned PB
    on the window x (T,N scaled) replayed at every speed, in one batched teacher-forced pass
    (eq. (7) with r = REC_R): returns (K,) the best over speeds and (K,) the speed it was at."""
    model = _scoring_model(tm, dtype)
    K, V = len(tm.names), len(speeds)
    Xv, n = _replayed(np.asarray(x, dtype=np.float64), speeds)
    X = torch.as_tensor(Xv, dtype=dtype)  # (V,T,N)
    Xb = X.repeat(K, 1, 1)  # (K*V,T,N): candidate k*V + v is PB k on the window at speed v
    pbo = tm.pb.to(dtype).repeat_interleave(V, 0)  # (K*V,P)
    W4x, W4h, bias, Wo, bo, h0 = gru.effective(model, pbo)
    Y = gru.forward(W4x, W4h, bias, Wo, bo, h0, Xb, REC_R)[4]  # (S,K*V,N)
    e = Y - Xb.transpose(0, 1)[1:]
    S = e.shape[0]
    t = torch.arange(S)[:, None]
    valid = ((t >= burn) & (t < torch.as_tensor(n - 1).repeat(K)[None, :])).to(e.dtype)  # (S,K*V)
    mse = ((e * e).sum(2) * valid).sum(0) / valid.sum(0).clamp(min=1)  # (K*V,)
    mse = mse.reshape(K, V).double().numpy()
    best = mse.argmin(1)
    return mse[np.arange(K), best], np.asarray(speeds)[best]


# Margin of the pruned scoring in units of the confidence's temperature τ (calibration
# "mse_temperature"): a primitive dropped is > best + 30 τ, so its weight exp(−Δ/τ) in
# recognize's confidence is < e^−30 ≈ 1e-13, and the K − 1 of them move the confidence < 1e-11.
PRUNE_MARGIN_T = 30.0


@dataclass
class Scores:
    mse: np.ndarray  # (K,) each learned PB's mse at its best speed; where not `exact`, a lower bound of it above best + margin
    speed: np.ndarray  # (K,) that speed (REC_SPEEDS; the best one where `exact`)
    exact: np.ndarray  # (K,) bool
    steps: int  # candidate-steps run
    full_steps: int  # candidate-steps of the full pass (_score_learned)


@torch.no_grad()
def _score_pruned(tm, x: np.ndarray, burn: int, margin: float, speeds=REC_SPEEDS, dtype=torch.float32) -> Scores:
    """What _score_learned computes, by branch and bound (prune.py): the argmin and its speed, and
    the mse of every primitive within `margin` of the best, are the full pass's (1e-6); the others
    get a lower bound of theirs (> best + margin). Only r = 1 continues exactly across chunks."""
    model = _scoring_model(tm, dtype)
    K, V = len(tm.names), len(speeds)
    Xv, n = _replayed(np.asarray(x, dtype=np.float64), speeds)
    X = torch.as_tensor(Xv, dtype=dtype).repeat(K, 1, 1)  # (K*V,T,N): candidate k*V + v is PB k at speed v
    pbo = tm.pb.to(dtype).repeat_interleave(V, 0)  # (K*V,P)
    p = prune.pruned_mse(*gru.effective(model, pbo), X, np.tile(n - 1, K), burn, np.repeat(np.arange(K), V), margin)
    val, ex = p.value.reshape(K, V), p.exact.reshape(K, V)
    best = val.argmin(1)
    ar = np.arange(K)
    return Scores(mse=val[ar, best], speed=np.asarray(speeds)[best], exact=ex[ar, best], steps=p.steps,
                  full_steps=p.full_steps)


def _temperature(cal: dict) -> float:
    return max(cal.get("mse_temperature", cal.get("sse_temperature", 1.0)), 1e-12)


def _hold_ratio(X: torch.Tensor, burn: int, mse: float) -> float:
    """The network's one-step SSE on a window over that of predicting "no motion" (x(t+1) = x(t)).
    A taught motion is predicted far better than by holding still; a motion the network does not
    know is not, even when a poorly learned, nearly still primitive matches its PB (issue 9) —
    but neither is a window on a taught pose being held, so it is a diagnostic only."""
    hold = float(((X[1:] - X[:-1])[burn:] ** 2).sum(1).mean())  # per step, as mse
    return mse / max(hold, 1e-12)


# Floor (scaled units: 1 % of a joint's range, the fidelity report's "moving" cut) under the
# norm that motion_mismatch divides by, so that a primitive that barely moves is not a 0/0.
MOTION_FLOOR = 0.01


def _std_envelope(take: np.ndarray, T: int) -> tuple[np.ndarray, np.ndarray]:
    """(N,) min and max over every length-min(T, len) stretch of `take` of each joint's std:
    what a window of T frames cut anywhere out of the taught motion shows."""
    x = np.asarray(take, dtype=np.float64)
    L = min(T, len(x))
    c1 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x, 0)])
    c2 = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x * x, 0)])
    m = (c1[L:] - c1[:-L]) / L
    sd = np.sqrt(np.clip((c2[L:] - c2[:-L]) / L - m * m, 0, None))  # (offsets, N)
    return sd.min(0), sd.max(0)


def motion_mismatch(tm, window, k: int) -> float:
    """How far the window's motion is from primitive k's taught take: per joint, how much the
    window's std lies outside the range of stds of same-length stretches of the take, as a norm
    over joints relative to the take's (max) stds. 0 when every joint moves as much as some
    stretch of the take does; ~1 when a still window meets a moving primitive or the window
    moves joints the take keeps still. nan without stored takes (older blobs).

    Why (issue 9): the one-step error cannot refuse a mostly still window if some primitive's
    prediction barely moves; the taught take says how much each joint should move."""
    if tm.takes is None:
        return float("nan")
    x = np.asarray(window, dtype=np.float64)
    lo, hi = _std_envelope(np.asarray(tm.takes[k], dtype=np.float64), len(x))
    s = x.std(0)
    off = np.clip(s - hi, 0, None) + np.clip(lo - s, 0, None)
    return float(np.linalg.norm(off) / (np.linalg.norm(hi) + MOTION_FLOOR))


def _window(tm, window) -> tuple[torch.Tensor, int]:
    cfg, model = tm.cfg, tm.model
    p0 = next(model.parameters())
    X = torch.as_tensor(np.asarray(window, dtype=np.float64), dtype=p0.dtype, device=p0.device)
    if X.ndim != 2 or X.shape[1] != cfg.n_in:
        raise RNNPBError(f"recognize: window must be (T, {cfg.n_in}), got {tuple(X.shape)}")
    T = X.shape[0]
    if T < 3:
        raise RNNPBError("recognize: window needs at least 3 frames")
    return X, min(cfg.rec_burn_in, max(0, T - 3))


@torch.no_grad()
def infer_pb(tm, window, iters: int | None = None) -> tuple[np.ndarray, float]:
    """PB output (P,) that best predicts `window` (T,N scaled), and its one-step RMSE."""
    cfg, model = tm.cfg, tm.model
    X, burn = _window(tm, window)
    T = X.shape[0]
    dt, dev = X.dtype, X.device
    if cfg.cell == "gru":  # the learned PB that predicts the window best, at its best speed (margin 0: the argmin)
        mse = _score_pruned(tm, X.cpu().numpy(), burn, margin=0.0).mse
        k = int(np.argmin(mse))
        return tm.pb[k].cpu().numpy(), math.sqrt(mse[k] / cfg.n_in)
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


def recognize(tm, window, raw: bool = False, full_names=None, full_pass: bool = False) -> Recognition:
    """Name the motion in `window`.

    window: (T,N) scaled, or raw radians with raw=True (uses tm.scaling); with
    full_names (e.g. PALRO_JOINTS) the model's joints are picked by name out
    of a wider (T, len(full_names)) array first. full_pass (gru): score every candidate to
    the end (_score_learned), the reference the pruned scoring is checked and benched against.
    """
    x = np.asarray(window, dtype=np.float64)
    if full_names is not None or raw:
        if tm.scaling is None:
            raise RNNPBError("recognize: this model has no joint scaling; pass scaled data")
        if full_names is not None:
            x = tm.scaling.pick(x, full_names)
        if raw:
            x = tm.scaling.to_net(x)
    learned = tm.pb.cpu().numpy()  # (K,P)
    cal = tm.calibration
    pb_thr = cal.get("pb_threshold", math.inf)
    err_thr = cal.get("err_threshold", math.inf)
    speed = 1.0
    if tm.cfg.cell == "gru":
        X, burn = _window(tm, x)
        # (K,) each learned PB at its best replay speed; pruned: a primitive whose weight below
        # would be < e^-30 gets a lower bound of its mse instead (weight < e^-30 too)
        if full_pass:
            mse_k, speed_k = _score_learned(tm, x, burn)
        else:
            sc = _score_pruned(tm, x, burn, margin=PRUNE_MARGIN_T * _temperature(cal))
            mse_k, speed_k = sc.mse, sc.speed
        k = int(np.argmin(mse_k))  # the learned primitive that predicts the window best
        pb, speed = learned[k], float(speed_k[k])
        err = math.sqrt(mse_k[k] / tm.cfg.n_in)
        hold = _hold_ratio(X, burn, float(mse_k[k]))
        d = np.linalg.norm(learned - pb[None], axis=1)  # (K,)
        # tempered likelihood ratio over the learned PBs: two that predict the window about
        # equally well share the confidence (calibrated on the training takes' variants)
        w = np.exp(-(mse_k - mse_k[k]) / _temperature(cal))
    else:
        pb, err = infer_pb(tm, x)
        d = np.linalg.norm(learned - pb[None], axis=1)  # (K,)
        k = int(np.argmin(d))
        sigma = cal.get("sigma", 0.1)
        w = np.exp(-(d**2 - d[k] ** 2) / (2 * sigma**2))  # softmax of -d²/2σ², shifted for stability
    conf = float(w[k] / w.sum())
    motion = motion_mismatch(tm, x, k)
    ok = d[k] <= pb_thr and err <= err_thr and not motion > cal.get("motion_threshold", math.inf)
    if tm.cfg.cell != "gru":
        hold = float("nan")
    # hold_ratio is reported, not used to reject: a take that holds a pose (a reach) is
    # predicted as well by holding still, so a live window on its hold was refused (measured)
    return Recognition(name=tm.names[k] if ok else "unknown", nearest=tm.names[k], confidence=conf if ok else 0.0,
                       pb=pb, pb_distance=float(d[k]), error=err, distances=dict(zip(tm.names, d.tolist())),
                       hold_ratio=hold, motion_mismatch=motion, speed=speed)


def calibrate(tm, takes, seed: int = 0, noise: float = 0.01) -> dict:
    """Rejection thresholds from the training takes (list of (T_k,N) scaled) and their variants."""
    rng = np.random.default_rng(seed)
    learned = tm.pb.cpu().numpy()
    dists, errs, own_sse, holds, motions, confused = [], [], [], [], [], 0
    for k, x in enumerate(takes):
        for v in [x] + variants(x, rng, noise=noise):
            if tm.cfg.cell == "gru":  # the full pass: own_sse needs the own primitive's exact mse, named or not
                X, burn = _window(tm, v)
                mse_k, _ = _score_learned(tm, v, burn)
                best = int(np.argmin(mse_k))
                pb, err = learned[best], math.sqrt(mse_k[best] / tm.cfg.n_in)
                own_sse.append(float(mse_k[k]))
                holds.append(_hold_ratio(X, burn, float(mse_k[best])))
                confused += best != k
            else:
                pb, err = infer_pb(tm, v)
            dists.append(float(np.linalg.norm(learned[k] - pb)))
            motions.append(motion_mismatch(tm, v, k))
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
        # gru: softmax temperature of the one-step error per step of the learned PBs (the median own fit)
        **({"mse_temperature": float(np.median(own_sse)), "hold_threshold": m * max(holds)} if own_sse else {}),
        "cal_confusions": float(confused),
        # a window whose joints move unlike any stretch of the named take is refused (issue 9)
        **({"motion_threshold": m * max(motions), "cal_max_motion": max(motions)} if tm.takes is not None else {}),  # calibration variants named as another primitive (gru)
    }


# -- telling primitives apart (issue 19: `palro train` names the pairs) --------------------
ALIKE_TAKES = 0.25  # take_distance below this: the PBs of the two may not tell them apart
CLOSE_PB = 0.05  # PB distance below this after training: recognition may confuse the two


def take_distance(a: np.ndarray, b: np.ndarray) -> float:
    """How unlike two takes (T,N scaled) are: the RMS difference over their common length,
    relative to the larger of their RMS motions away from their start poses (0 = the same
    motion, ~1.4 = unrelated ones of the same size). A gesture and its noisy or ±10 % amplitude
    copy are 0.1-0.2 apart (a time-warped copy of an oscillation is not: its phase drifts); the
    closest pair of different gestures of the motion suite (hand-made and generated) is 0.29 apart."""
    n = min(len(a), len(b))
    a, b = np.asarray(a[:n], float), np.asarray(b[:n], float)
    scale = max(float(np.sqrt(np.mean((a - a[0]) ** 2))), float(np.sqrt(np.mean((b - b[0]) ** 2))), 1e-3)
    return float(np.sqrt(np.mean((a - b) ** 2))) / scale


def alike_takes(sequences, names, threshold: float = ALIKE_TAKES) -> list[tuple[str, str, float]]:
    """(name, name, distance) of the pairs of takes closer than threshold, closest first."""
    pairs = [(names[i], names[j], take_distance(sequences[i], sequences[j]))
             for i in range(len(names)) for j in range(i + 1, len(names))]
    return sorted((p for p in pairs if p[2] < threshold), key=lambda p: p[2])


def close_pbs(tm, threshold: float = CLOSE_PB) -> list[tuple[str, str, float]]:
    """(name, name, PB distance) of a trained model's primitive pairs closer than threshold."""
    pb = tm.pb.detach().cpu().numpy()
    pairs = [(tm.names[i], tm.names[j], float(np.linalg.norm(pb[i] - pb[j])))
             for i in range(len(pb)) for j in range(i + 1, len(pb))]
    return sorted((p for p in pairs if p[2] < threshold), key=lambda p: p[2])
