"""Training the RNNPB: hand-written batched BPTT for the weights, eq.(5) for the PB.

All K primitives run at once as one zero-padded batch (K, S, ·) with S = T-1
prediction steps; a mask drops padded steps from the error. The forward pass
keeps every activation, the backward pass is a loop of small matmuls, and the
weight gradients are then a few big matmuls over all (k, t). This is the same
maths as RNNPB.forward + autograd (tests check it) without the per-op graph.

Error (docs/rnnpb.md):  e_kt = y_kt - x_d(k, t+1) in scaled units,
  E_k = 1/2 Σ_t |e_kt|²                       per primitive (Tani's E),
  L   = Σ_k E_k / n_valid_steps               what the weights descend,
  RMSE = sqrt(Σ |e|² / (n_valid_steps · N))   reported, in scaled units.
The PB delta of eq.(5) is δ^bp_t = -∂(E_k/S_k)/∂u_t, with S_k the primitive's
number of prediction steps: each PB sees its own primitive's mean error, so
its speed does not depend on K or on the sequence length, and it stays slow
next to the weights. With Tani's raw E_k and Table 1's η1 = η2 = 0.9 every PB
ran into the same saturated corner of the α_pb = 5 sigmoid within a few
iterations (the common-mode error that the biases learn later), and stayed.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from typing import Callable, Iterator

import numpy as np
import torch

from palro_svc.rnnpb.config import RNNPBConfig, make_config
from palro_svc.rnnpb.data import pad_sequences
from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.rnnpb.model import PARAM_NAMES, RNNPB


def step_mask(lengths: torch.Tensor, S: int) -> torch.Tensor:
    """(K, S) 1.0 where step t predicts a real frame (t < T_k - 1)."""
    return (torch.arange(S, device=lengths.device)[None, :] < (lengths[:, None] - 1)).to(torch.get_default_dtype())


@torch.no_grad()
def bptt(model: RNNPB, X: torch.Tensor, mask: torch.Tensor, u: torch.Tensor, r: torch.Tensor,
         noise: torch.Tensor | None = None, need_weight_grads: bool = True, var_loss: float = 0.0,
         var_loss_norm: bool = False):
    """Forward + backward through time for a padded batch.

    X (K,T,N) teacher, mask (K,S), u (K,S,P) or (K,1,P) PB internal values,
    r (S,) teacher ratio of eq.(7) per step, noise (K,S,N) added to the input after eq.(7).
    Returns (L, sse_k (K,), grads {name: tensor} of L or None, g_u = ∂L/∂u).
    var_loss λ > 0 adds the anti-collapse term (docs/rnnpb.md, "Known gap")
      L_var = λ Σ_k Σ_j w_kj (var_t y_kj − var_t x_d,kj)²   over each primitive's real steps,
    w_kj = 1 or, with var_loss_norm, 1/(var_t x_d,kj + 1e-4)² (relative mismatch; 1e-4 = std 0.01
    floor); L then includes it, sse_k does not.
    Inside, tensors are time-major (S,K,·) so that each step reads a
    contiguous slice; α is folded into addmm (beta=α, alpha=α) to save an op
    per step: per-op overhead, not flops, is the cost at this size.
    """
    cfg = model.cfg
    a, apb = cfg.alpha, cfg.alpha_pb
    K, T, N = X.shape
    S = T - 1
    p = {n: getattr(model, n).detach() for n in PARAM_NAMES}
    # fold the fixed joint normalisation (model.step) into effective weights: the loops below
    # then run eqs.(2)-(4) in scaled units unchanged; the weight gradients are mapped back at the end
    mu, sd = model.x_mean, model.x_scale
    v_i, w_o, b_o = p["v_i"], p["w_o"], p["b_o"]
    p["v_i"], p["w_o"], p["b_o"] = v_i / sd[:, None], w_o * sd, b_o * sd + mu
    h_shift = (mu / sd) @ v_i  # (H,) the input mean's share of eq.(2)
    Xt = X.transpose(0, 1)  # (T,K,N)
    teach = Xt[:S]  # (S,K,N)
    nz = None if noise is None else noise.transpose(0, 1)  # (S,K,N) added to the whole input
    D = Xt[1:]  # (S,K,N) targets: the next frame
    m = mask.T.contiguous()  # (S,K)
    pbo = torch.sigmoid(apb * u).transpose(0, 1)  # (S|1,K,P) PB output
    Zpb = pbo @ p["v_pb"] + (p["b_h"] - h_shift)  # (S|1,K,H)
    c_init = torch.sigmoid(a * p["c0"]).expand(K, -1)  # (K,M)
    teacher_forced = bool(torch.all(r[1:] == 1.0))

    # ---- forward, eqs.(2)-(4) and (7) ----
    Hs, Cs = [], []
    c = c_init
    if teacher_forced:
        if nz is not None:
            teach = teach + nz
        Zpre = (teach @ p["v_i"] + Zpb).contiguous()  # (S,K,H) input+PB terms of eq.(2), one matmul
        for t in range(S):
            h = torch.addmm(Zpre[t], c, p["v_c"], beta=a, alpha=a).sigmoid_()  # eq.(2) then eq.(1)
            c = torch.addmm(p["b_c"], h, p["w_c"], beta=a, alpha=a).sigmoid_()  # eq.(4)
            Hs.append(h)
            Cs.append(c)
        Hs = torch.stack(Hs)  # (S,K,H)
        Y = Hs @ p["w_o"] + p["b_o"]  # (S,K,N) eq.(3) for all steps at once
        Xin = teach
    else:
        W = torch.cat([p["w_o"], p["w_c"]], 1)  # (H, N+M): output and context in one matmul
        bW = torch.cat([p["b_o"], p["b_c"]])
        xs, ys = [], []
        y = None
        for t in range(S):
            x = teach[0] if t == 0 else torch.lerp(y, teach[t], r[t])  # eq.(7): (1-r)·y(t-1) + r·x_d(t)
            if nz is not None:  # noise on the fed-back part too: the rollout learns to pull back to the demo
                x = x + nz[t]
            zh = torch.addmm(Zpb[min(t, Zpb.shape[0] - 1)], x, p["v_i"])
            h = torch.addmm(zh, c, p["v_c"], beta=a, alpha=a).sigmoid_()
            oc = torch.addmm(bW, h, W)
            y, c = oc[:, :N], (a * oc[:, N:]).sigmoid_()
            xs.append(x)
            ys.append(y)
            Hs.append(h)
            Cs.append(c)
        Hs, Y, Xin = torch.stack(Hs), torch.stack(ys), torch.stack(xs)
    Cs = torch.stack(Cs)  # (S,K,M) context outputs
    e = (Y - D) * m[..., None]  # (S,K,N)
    n_valid = m.sum()
    sse_k = (e * e).sum((0, 2))  # (K,)
    L = 0.5 * sse_k.sum() / n_valid

    # ---- backward through time ----
    dY = e / n_valid  # ∂L/∂y  (S,K,N)
    if var_loss > 0:  # per primitive and joint, match the rollout's temporal variance to the teacher's
        Sk = m.sum(0)[:, None]  # (K,1) real steps
        mw = m[..., None]
        yc = (Y - (Y * mw).sum(0) / Sk) * mw  # (S,K,N) centred, padding zeroed
        dc_ = (D - (D * mw).sum(0) / Sk) * mw
        var_y, var_d = (yc * yc).sum(0) / Sk, (dc_ * dc_).sum(0) / Sk  # (K,N)
        w = 1.0 / (var_d + 1e-4) ** 2 if var_loss_norm else torch.ones_like(var_d)
        diff = var_y - var_d
        L = L + var_loss * (w * diff * diff).sum()
        dY = dY + (var_loss * w * 2 * diff * 2 / Sk) * yc  # Σ_t yc = 0, so the mean's path drops out
    dsh = a * Hs * (1 - Hs)  # α·f(1-f): derivative of eq.(1), hidden  (S,K,H)
    dsc = a * Cs * (1 - Cs)  # same for context  (S,K,M)
    dc = torch.zeros_like(c_init)  # ∂L/∂(context output of step t), arriving from step t+1
    dZh, dZc = [None] * S, [None] * S
    if teacher_forced:
        DYo = (dY @ p["w_o"].T).contiguous()  # (S,K,H) output part of ∂L/∂h, all steps at once
        wcT, vcT = p["w_c"].T.contiguous(), p["v_c"].T.contiguous()
        for t in range(S - 1, -1, -1):
            dzc = dc * dsc[t]
            dzh = torch.addmm(DYo[t], dzc, wcT).mul_(dsh[t])
            dc = dzh @ vcT
            dZh[t], dZc[t] = dzh, dzc
        dYt = dY
    else:
        WT = W.T.contiguous()  # (N+M, H)
        VT = torch.cat([p["v_i"], p["v_c"]], 0).T.contiguous()  # (H, N+M)
        dyfb = torch.zeros_like(dY[0])  # ∂L/∂y_t through the next step's input (eq.(7) feedback)
        dys = [None] * S
        for t in range(S - 1, -1, -1):
            dy = dY[t] + dyfb
            dzc = dc * dsc[t]
            dzh = (torch.cat([dy, dzc], 1) @ WT).mul_(dsh[t])
            dxc = dzh @ VT
            dc = dxc[:, N:]
            if t > 0:
                dyfb = (1 - r[t]) * dxc[:, :N]
            dZh[t], dZc[t], dys[t] = dzh, dzc, dy
        dYt = torch.stack(dys)
    dZh, dZc = torch.stack(dZh), torch.stack(dZc)  # (S,K,H), (S,K,M)
    # gradient w.r.t. the PB internal value u: dZh -> PB output -> u
    if u.shape[1] == 1:
        g_pbo = dZh.sum(0, keepdim=True) @ p["v_pb"].T  # (1,K,P): a tied PB sums all steps
    else:
        g_pbo = dZh @ p["v_pb"].T  # (S,K,P)
    g_u = (g_pbo * apb * pbo * (1 - pbo)).transpose(0, 1)  # back to (K,S|1,P)
    grads = None
    if need_weight_grads:
        Cin = torch.cat([c_init[None], Cs[:-1]], 0)  # (S,K,M) context fed into each step
        f = lambda A: A.reshape(S * K, -1)  # noqa: E731  flatten (t,k) into one matmul dimension
        gz = f(dZh)
        grads = {
            "v_i": f((Xin - mu) / sd).T @ gz,
            "v_c": f(Cin).T @ gz,
            "v_pb": f(pbo.expand(S, K, -1)).T @ gz,
            "b_h": gz.sum(0),
            "w_o": (f(Hs).T @ f(dYt)) * sd,
            "b_o": f(dYt).sum(0) * sd,
            "w_c": f(Hs).T @ f(dZc),
            "b_c": f(dZc).sum(0),
            "c0": (dc * a * c_init * (1 - c_init)).sum(0),
        }
    return L, sse_k, grads, g_u


def _clip_rows(g: torch.Tensor, max_norm: float) -> torch.Tensor:
    """Scale each PB step vector g[k, t] (P,) to norm <= max_norm (0 = no clip).

    Not in the paper: closed-loop BPTT gives rare huge δ^bp that would throw a
    PB into the flat tail of the α_pb = 5 sigmoid, where it never comes back.
    """
    if max_norm <= 0:
        return g
    n = g.norm(dim=-1, keepdim=True)
    return g * torch.clamp(max_norm / (n + 1e-12), max=1.0)


def pb_delta_update(u, delta, du_prev, mask, cfg: RNNPBConfig):
    """eq.(5):  Δu^t = η1 [k1 Σ_{τ=t-l/2}^{t+l/2} δ^bp_τ + k2 (u^{t+1} - 2u^t + u^{t-1})] + η2 Δu^{t-1}.

    u, delta, du_prev (K,S,P) (or (K,1,P) tied); mask (K,S).
    The window is cut at the ends of each sequence (no padding enters) and the
    Laplacian uses u^{-1} := u^0 and u^{T_k} := u^{T_k - 1} (no pull at the ends).
    Momentum: cfg.pb_momentum == "iteration" uses Δu of the same t at the
    previous learning iteration (Tani 2003); "time" uses Δu^{t-1} of this
    iteration, as the paper literally writes. cfg.pb_step_clip caps the norm
    of the η1[...] term per (k, t) (0 = the formula as written). Returns (u_new, du).
    """
    K, S, P = u.shape
    if S == 1:  # tied PB: one u per primitive, the window is the whole sequence
        g = _clip_rows(cfg.eta1 * cfg.k1 * (delta * mask[..., None]).sum(1, keepdim=True), cfg.pb_step_clip)
        du = g + cfg.eta2 * du_prev
        return u + du, du
    m = mask[..., None]  # (K,S,1)
    d = delta * m
    h = cfg.l // 2
    cs = torch.cat([torch.zeros_like(d[:, :1]), d.cumsum(1)], 1)  # (K,S+1,P)
    t = torch.arange(S, device=u.device)
    hi = torch.clamp(t + h, max=S - 1) + 1
    lo = torch.clamp(t - h, min=0)
    win = cs[:, hi] - cs[:, lo]  # (K,S,P) Σ δ over [t-l/2, t+l/2]; padded δ are zero
    prev = torch.cat([u[:, :1], u[:, :-1]], 1)
    nxt_valid = torch.cat([mask[:, 1:], torch.zeros_like(mask[:, :1])], 1)[..., None]  # t+1 still real?
    nxt = torch.where(nxt_valid > 0, torch.cat([u[:, 1:], u[:, -1:]], 1), u)
    g = _clip_rows(cfg.eta1 * (cfg.k1 * win + cfg.k2 * (nxt - 2 * u + prev)) * m, cfg.pb_step_clip)
    if cfg.pb_momentum == "iteration":
        du = g + cfg.eta2 * du_prev
    else:
        steps, acc = [], torch.zeros_like(g[:, 0])
        for s in range(S):
            acc = g[:, s] + cfg.eta2 * acc
            steps.append(acc)
        du = torch.stack(steps, 1)
    du = du * m
    return u + du, du


class Trainer:
    """Drives training one iteration at a time (a service can checkpoint between).

    sequences: list of (T_k, N) arrays in scaled units, one per primitive.
    """

    def __init__(self, cfg: RNNPBConfig, sequences, names=None, device: str | torch.device = "cpu"):
        if cfg.num_threads > 0:
            torch.set_num_threads(cfg.num_threads)  # tiny matrices: threading only adds overhead
        self.cfg, self.device = cfg, torch.device(device)
        self.dtype = getattr(torch, cfg.dtype)
        Xn, lengths = pad_sequences(sequences)
        if Xn.shape[2] != cfg.n_in:
            raise RNNPBError(f"sequences have {Xn.shape[2]} joints, config n_in is {cfg.n_in}")
        K, T, _ = Xn.shape
        self.names = list(names) if names is not None else [f"p{k}" for k in range(K)]
        if len(self.names) != K:
            raise RNNPBError("one name per sequence")
        self.X = torch.tensor(Xn, dtype=self.dtype, device=self.device)  # (K,T,N)
        self.lengths = torch.tensor(lengths, device=self.device)
        self.mask = step_mask(self.lengths, T - 1).to(self.dtype)  # (K,S)
        self.gen = torch.Generator().manual_seed(cfg.seed)  # CPU generator: same numbers on any device
        self.model = RNNPB(cfg, generator=self.gen).to(self.device)
        if cfg.io_norm == "data":  # per-joint mean / std over all real frames (see docs/rnnpb.md)
            valid = torch.cat([self.X[k, : int(n)] for k, n in enumerate(self.lengths)])
            self.model.set_io_norm(valid.mean(0), valid.std(0, unbiased=False).clamp(min=cfg.io_norm_floor))
        S_u = T - 1 if cfg.pb_time_varying else 1
        self.u = (torch.randn(K, 1, cfg.n_pb, generator=self.gen, dtype=self.dtype) * cfg.pb_init_std
                  ).expand(K, S_u, cfg.n_pb).clone().to(self.device)  # (K,S|1,P), constant over t at start
        self.du = torch.zeros_like(self.u)
        self.params = [getattr(self.model, n) for n in PARAM_NAMES if getattr(self.model, n).requires_grad]
        self.opt = torch.optim.Adam(self.params, lr=cfg.adam_lr) if cfg.optimizer == "adam" else None
        self.iteration = 0
        self.curve: list[tuple[int, float]] = []

    # -- schedules ------------------------------------------------------------
    def teacher_ratio(self, it: int) -> float:
        """Training teacher ratio r of eq.(7) at iteration it (1 = teacher forcing)."""
        c = self.cfg
        if c.closed_loop == "none":
            return 1.0
        q = it / c.max_iters
        if q < c.cl_ramp_frac:
            return c.r_train_start + (c.r_train_hold - c.r_train_start) * q / c.cl_ramp_frac
        if q < c.cl_anneal_start:
            return c.r_train_hold
        if q < c.cl_anneal_end:
            return c.r_train_hold + (c.r_train_end - c.r_train_hold) * (q - c.cl_anneal_start) / (
                c.cl_anneal_end - c.cl_anneal_start)
        return c.r_train_end

    def teacher_ratios(self, it: int) -> torch.Tensor:
        """(S,) teacher ratio of eq.(7) for each step of iteration it."""
        S = self.X.shape[1] - 1
        return torch.full((S,), self.teacher_ratio(it), dtype=self.dtype, device=self.device)

    def train_steps(self, it: int) -> int:
        """Prediction steps trained at iteration it (a prefix of the padded batch)."""
        return self.X.shape[1] - 1

    def lr(self, it: int) -> float:
        c = self.cfg
        q = min(1.0, it / c.max_iters)
        return c.adam_lr_final + 0.5 * (c.adam_lr - c.adam_lr_final) * (1 + math.cos(math.pi * q))

    # -- one iteration --------------------------------------------------------
    def step(self) -> tuple[int, float]:
        """One BPTT iteration over all primitives; returns (iteration, rmse before the update)."""
        c, S = self.cfg, self.train_steps(self.iteration)
        r = self.teacher_ratios(self.iteration)[:S]
        X, mask = self.X[:, : S + 1], self.mask[:, :S]
        u = self.u if self.u.shape[1] == 1 else self.u[:, :S]
        noise = None
        if c.input_noise > 0:
            noise = (torch.randn(X[:, :S].shape, generator=self.gen, dtype=self.dtype) * c.input_noise).to(self.device)
        vl = c.var_loss if c.var_loss > 0 and self.teacher_ratio(self.iteration) == 0.0 else 0.0  # closed loop only
        L, sse_k, grads, g_u = bptt(self.model, X, mask, u, r, noise, var_loss=vl, var_loss_norm=c.var_loss_norm)
        n_valid = mask.sum()
        rmse = math.sqrt(float(sse_k.sum() / (n_valid * c.n_in)))
        if not math.isfinite(rmse):
            raise RNNPBError(f"training diverged at iteration {self.iteration} (rmse {rmse})")
        with torch.no_grad():
            if self.opt is None:  # "paper": plain gradient descent with rate β
                for n in PARAM_NAMES:
                    prm = getattr(self.model, n)
                    if prm.requires_grad:
                        prm -= c.beta * grads[n]
            else:
                for n in PARAM_NAMES:
                    prm = getattr(self.model, n)
                    if prm.requires_grad:
                        prm.grad = grads[n]
                torch.nn.utils.clip_grad_norm_(self.params, c.grad_clip)
                for gr in self.opt.param_groups:
                    gr["lr"] = self.lr(self.iteration)
                self.opt.step()
            # eq.(5) with δ^bp = -∂(E_k/S_k)/∂u = -(n_valid/S_k)·∂L/∂u
            scale = (n_valid / mask.sum(1))[:, None, None]  # (K,1,1)
            if u.shape[1] == self.u.shape[1]:
                self.u, self.du = pb_delta_update(self.u, -g_u * scale, self.du, mask, c)
            else:  # a time-varying PB trained on a prefix: update that prefix only
                un, dun = pb_delta_update(u, -g_u * scale, self.du[:, :S], mask, c)
                self.u, self.du = torch.cat([un, self.u[:, S:]], 1), torch.cat([dun, self.du[:, S:]], 1)
        self.iteration += 1
        self.curve.append((self.iteration, rmse))
        return self.iteration, rmse

    def __iter__(self) -> Iterator[tuple[int, float]]:
        while self.iteration < self.cfg.max_iters:
            yield self.step()

    def run(self, max_iters: int | None = None, target_rmse: float | None = None,
            callback: Callable[[int, float], bool | None] | None = None) -> tuple[int, float]:
        """Train until max_iters (default cfg.max_iters), rmse <= target, or callback returns True."""
        max_iters = self.cfg.max_iters if max_iters is None else max_iters
        target = self.cfg.target_rmse if target_rmse is None else target_rmse
        it, rmse = self.iteration, float("nan")
        while self.iteration < max_iters:
            it, rmse = self.step()
            if (callback is not None and callback(it, rmse)) or rmse <= target:
                break
        return it, rmse

    # -- results --------------------------------------------------------------
    def pb_vectors(self) -> torch.Tensor:
        """(K,P) one PB per primitive: the PB output averaged over its real steps."""
        pbo = self.model.pb_output(self.u).expand(-1, self.mask.shape[1], -1)
        return (pbo * self.mask[..., None]).sum(1) / self.mask.sum(1, keepdim=True)

    def sequences(self) -> list[np.ndarray]:
        return [self.X[k, : int(n)].cpu().numpy() for k, n in enumerate(self.lengths)]

    def export(self, scaling=None, calibrate: bool = True):
        """The trained model as a TrainedRNNPB (what a service stores and serves)."""
        from palro_svc.rnnpb.store_format import TrainedRNNPB

        tm = TrainedRNNPB(cfg=self.cfg, model=self.model, names=list(self.names), pb=self.pb_vectors().detach().cpu(),
                          start_poses=self.X[:, 0].detach().cpu(), scaling=scaling, curve=list(self.curve))
        if calibrate:
            from palro_svc.rnnpb.recognize import calibrate as _cal

            tm.calibration = _cal(tm, self.sequences())
        return tm

    # -- checkpoint / exact resume --------------------------------------------
    def state_dict(self) -> dict:
        return {
            "config": dataclasses.asdict(self.cfg), "iteration": self.iteration, "names": list(self.names),
            "model": {n: t.detach().cpu().clone() for n, t in self.model.state_dict().items()},
            "u": self.u.cpu().clone(), "du": self.du.cpu().clone(),
            # deepcopy: Adam updates its moment tensors in place, a live reference would drift
            "opt": copy.deepcopy(self.opt.state_dict()) if self.opt is not None else None,
            "rng": self.gen.get_state(), "curve": [list(x) for x in self.curve],
        }

    def load_state_dict(self, sd: dict) -> None:
        if make_config(sd["config"]) != self.cfg:
            raise RNNPBError("checkpoint was made with a different config")
        if list(sd["u"].shape) != list(self.u.shape):
            raise RNNPBError("checkpoint was made with different data (PB shape differs)")
        self.model.load_state_dict({k: v.to(self.device) for k, v in sd["model"].items()})
        self.u, self.du = sd["u"].to(self.device).clone(), sd["du"].to(self.device).clone()
        if self.opt is not None:
            self.opt.load_state_dict(sd["opt"])
        self.gen.set_state(sd["rng"])
        self.iteration = int(sd["iteration"])
        self.curve = [(int(i), float(r)) for i, r in sd["curve"]]
        self.names = list(sd["names"])
