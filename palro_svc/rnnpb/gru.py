"""The default RNNPB cell: a GRU with the PB vector as an extra input (docs/rnnpb.md).

Why a gated cell: trained free-running (eq. (7) inside training, r ramped 1 -> 0), the
paper's Elman cell settles into a fixed point on sustained oscillations and stops moving
at r = 0; the GRU's update gate z lets a unit keep its state across steps, so a rollout
holds its phase instead of decaying (measured in docs/rnnpb.md). The PB stays what tells
primitives apart: h0 is one learned vector shared by all, and the PB output
sigmoid(α_pb·u) (eq. (1)) is an input of every gate, so generation, recognition by PB
inference and Q-learning over PB vectors work as with the Elman cell.

One step, row vectors (K sequences, N joints, H hidden, P PB):
    x̂   = (x − μ) / σ                              fixed per-joint normalisation
    r   = σ(x̂ W_xr + pb W_pr + b_r + h W_hr)       reset gate
    z   = σ(x̂ W_xz + pb W_pz + b_z + h W_hz)       update gate
    n   = tanh(x̂ W_xn + pb W_pn + b_n + r ⊙ (h W_hn + b_hn))
    h'  = (1 − z) ⊙ n + z ⊙ h
    y   = (h' W_o + b_o) ⊙ σ + μ                    prediction of the next pose (scaled units)
`forward` is the autograd reference; training runs `bptt` below (hand-written, the same
maths, checked against autograd in tests/test_rnnpb_core.py).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from palro_svc.rnnpb.config import RNNPBConfig

GRU_PARAM_NAMES = ("W_x", "W_p", "W_h", "b", "b_hn", "W_o", "b_o", "h0")
NORM_NAMES = ("x_mean", "x_scale")


class GRUPB(nn.Module):
    weight_names = GRU_PARAM_NAMES

    def __init__(self, cfg: RNNPBConfig, generator: torch.Generator | None = None):
        super().__init__()
        self.cfg = cfg
        N, H, P = cfg.n_in, cfg.gru_hidden, cfg.n_pb
        dt = getattr(torch, cfg.dtype)
        a = cfg.init_scale / math.sqrt(H)  # PyTorch's GRU init: U(±1/sqrt(H))

        def uni(*shape: int) -> nn.Parameter:
            return nn.Parameter((torch.rand(*shape, generator=generator, dtype=dt) * 2 - 1) * a)

        self.W_x, self.W_p, self.W_h = uni(N, 3 * H), uni(P, 3 * H), uni(H, 3 * H)  # gate columns [r, z, n]
        self.b = nn.Parameter(torch.zeros(3 * H, dtype=dt))
        self.b_hn = nn.Parameter(torch.zeros(H, dtype=dt))
        self.W_o = uni(H, N)
        self.b_o = nn.Parameter(torch.zeros(N, dtype=dt))
        self.h0 = nn.Parameter(torch.zeros(H, dtype=dt))  # shared by all primitives: only the PB differs
        self.register_buffer("x_mean", torch.zeros(N, dtype=dt))
        self.register_buffer("x_scale", torch.ones(N, dtype=dt))

    @property
    def H(self) -> int:
        return self.cfg.gru_hidden

    @torch.no_grad()
    def set_io_norm(self, mean, scale) -> None:
        self.x_mean.copy_(torch.as_tensor(mean, dtype=self.x_mean.dtype))
        self.x_scale.copy_(torch.as_tensor(scale, dtype=self.x_scale.dtype))

    @torch.no_grad()
    def renormalize(self, mean, scale) -> None:
        """Change the fixed joint normalisation to (mean, scale) without changing what the network
        computes: the input and output weights absorb the change (x̂ W_x and (h W_o + b_o) σ + μ are
        the same functions of x and h). Why: a trained model taught a new take gets the
        normalisation of all its takes, so that a joint only the new take moves is not scaled by
        the floor of a joint that was still."""
        mean = torch.as_tensor(mean, dtype=self.x_mean.dtype, device=self.x_mean.device)
        scale = torch.as_tensor(scale, dtype=self.x_scale.dtype, device=self.x_scale.device)
        mu, sd = self.x_mean.clone(), self.x_scale.clone()
        self.b += ((mean - mu) / sd) @ self.W_x
        self.W_x *= (scale / sd)[:, None]
        self.b_o.copy_((self.b_o * sd + mu - mean) / scale)
        self.W_o *= (sd / scale)[None, :]
        self.set_io_norm(mean, scale)

    def initial_context(self, K: int) -> torch.Tensor:
        """(K, H) hidden state fed into step 0 (the same for every primitive)."""
        return self.h0.expand(K, -1)

    def pb_output(self, u: torch.Tensor) -> torch.Tensor:
        """PB internal value u -> PB output, eq. (1) with α_pb."""
        return torch.sigmoid(self.cfg.alpha_pb * u)

    def step(self, x: torch.Tensor, pb: torch.Tensor, h: torch.Tensor):
        """x (K,N) input, pb (K,P) PB output, h (K,H). Returns (y (K,N), next h)."""
        H = self.H
        xn = (x - self.x_mean) / self.x_scale
        gi = xn @ self.W_x + pb @ self.W_p + self.b
        gh = h @ self.W_h
        rz = torch.sigmoid(gi[:, : 2 * H] + gh[:, : 2 * H])
        n = torch.tanh(gi[:, 2 * H:] + rz[:, :H] * (gh[:, 2 * H:] + self.b_hn))
        h = n + rz[:, H:] * (h - n)
        return (h @ self.W_o + self.b_o) * self.x_scale + self.x_mean, h

    def forward(self, x_d: torch.Tensor, pb: torch.Tensor, r=1.0, noise: torch.Tensor | None = None):
        """Autograd reference: S = T-1 steps along x_d (K,T,N) with eq. (7)'s input mix, pb (K,P)
        or (K,1,P); noise (K,S,N) is added to the input. Returns y (K,S,N)."""
        K, T, _ = x_d.shape
        pb = pb.reshape(K, -1)
        h = self.initial_context(K)
        ys, y = [], None
        for t in range(T - 1):
            x = x_d[:, 0] if t == 0 else (1 - r) * y + r * x_d[:, t]
            if noise is not None:
                x = x + noise[:, t]
            y, h = self.step(x, pb, h)
            ys.append(y)
        return torch.stack(ys, 1)


def effective(model: GRUPB, pbo: torch.Tensor):
    """The per-step matrices with the normalisation and the PB folded in (autograd-tracked:
    a handful of ops per iteration carry the hand-computed gradients back to the parameters).

    pbo (K,P) PB outputs. Returns W4x (N,4H), W4h (H,4H) with gate columns [r, z, n_x, n_h]
    (n_x: input part of n, n_h: hidden part, which the reset gate multiplies), bias (K,4H),
    W_o' (H,N), b_o' (N,) in scaled units, and h0 (H,).
    """
    m, H, N = model, model.H, model.cfg.n_in
    dt = m.W_x.dtype
    sd, mu = m.x_scale, m.x_mean
    gp = pbo @ m.W_p + m.b - (mu / sd) @ m.W_x  # (K,3H): PB, bias and the input mean's share
    W4x = torch.cat([m.W_x / sd[:, None], torch.zeros(N, H, dtype=dt, device=sd.device)], 1)
    W4h = torch.cat([m.W_h[:, : 2 * H], torch.zeros(H, H, dtype=dt, device=sd.device), m.W_h[:, 2 * H:]], 1)
    bias = torch.cat([gp, m.b_hn.expand(gp.shape[0], H)], 1)
    return W4x, W4h, bias, m.W_o * sd, m.b_o * sd + mu, m.h0


class Workspace:
    """Buffers of one forward + backward pass and their per-step views, made once per shape.

    Why: the step loops are bound by per-op overhead (docs/rnnpb.md, "Hand-written BPTT");
    allocating the buffers and cutting them into per-step views costs about as much as the
    arithmetic of a pass, so a trainer keeps one workspace for all its iterations. What
    `forward` returns lives here: the next pass with the same workspace overwrites it."""

    def __init__(self):
        self.key = None

    def get(self, S: int, K: int, N: int, H: int, dt, dev) -> "Workspace":
        key = (S, K, N, H, dt, dev)
        if key == self.key:
            return self
        self.key = key
        e = lambda *shape: torch.empty(*shape, dtype=dt, device=dev)  # noqa: E731
        self.Xs, self.G, self.Nn, self.Hs, self.Y = e(S, K, N), e(S, K, 4 * H), e(S, K, H), e(S + 1, K, H), e(S, K, N)
        G = self.G
        self.gs, self.rzs, self.rs, self.zs, self.nxs, self.nhs = (v.unbind(0) for v in (
            G, G[..., : 2 * H], G[..., :H], G[..., H: 2 * H], G[..., 2 * H: 3 * H], G[..., 3 * H:]))
        self.ns, self.hs = self.Nn.unbind(0), self.Hs.unbind(0)
        self.coef = None  # the backward pass's buffers: made on its first use (recognition only runs forward)
        return self

    def for_backward(self) -> "Workspace":
        if self.coef is None:
            S, K, N, H, dt, dev = self.key
            e = lambda *shape: torch.empty(*shape, dtype=dt, device=dev)  # noqa: E731
            self.coef, self.Dc, self.DYo = e(S, K, 5, H), e(S, K, 5 * H), e(S, K, H)
            self.dyos, self.dyo1s = self.DYo.unbind(0), self.DYo.unsqueeze(2).unbind(0)  # dh(t) accumulates in DYo[t]
            self.dcs, self.d5s, self.cs = self.Dc.unbind(0), self.Dc.view(S, K, 5, H).unbind(0), self.coef.unbind(0)
            self.eye = torch.eye(H, dtype=dt, device=dev)
        return self


@torch.no_grad()
def forward(W4x, W4h, bias, Wo, bo, h0, X, r: float, noise=None, ws: Workspace | None = None):
    """Forward pass, time-major. X (K,T,N) teacher, r the teacher ratio of eq. (7) for this
    iteration (one value for all steps), noise (K,S,N) or None; ws the buffers to use (a new
    Workspace if None). h0 (H,) the learned initial context, or (K,H) one state per sequence: a
    teacher-forced pass (r = 1) continued from Hs[-1] of a pass over the steps before computes
    what one pass over both does (recognition's pruned scoring runs a window in chunks).

    The fed-back output is folded into the recurrence: step t's input is
    (1-r)·(h(t) W_o + b_o) + r·x_d(t) (+ noise), so its gate terms are
    h(t)·[(1-r) W_o W4x] + [(1-r) b_o W4x + (r·x_d(t) + noise) W4x], and the teacher's part of
    every step is one matmul up front. A step is then one matmul (h(t) times W4h + (1-r) W_o W4x)
    and four in-place elementwise ops; the inputs and outputs are two matmuls after the loop.
    Returns the buffers the backward pass needs: Xs (S,K,N) inputs, G (S,K,4H) gate values
    (r, z after the sigmoid; n_x, n_h pre-activations), Nn (S,K,H), Hs (S+1,K,H) with Hs[0] = h0,
    and Y (S,K,N)."""
    K, T, N = X.shape
    S, H = T - 1, h0.shape[-1]
    w = (ws or Workspace()).get(S, K, N, H, X.dtype, X.device)
    Xs, G, Nn, Hs, Y = w.Xs, w.G, w.Nn, w.Hs, w.Y
    Xt = X.transpose(0, 1)
    C = torch.mul(Xt[:S], r, out=Xs)  # the teacher's share of eq. (7) (+ noise), known up front; Xs is its buffer
    if noise is not None:
        C += noise.transpose(0, 1)
    g2 = G.view(S * K, 4 * H)
    torch.addmm(bias.repeat(S, 1), C.view(S * K, N), W4x, out=g2)
    if r != 1:
        G[1:] += (1 - r) * (bo @ W4x)
    x0 = Xt[0] if noise is None else Xt[0] + noise[:, 0]  # step 0 starts from the take's first frame
    torch.addmm(bias, x0, W4x, out=G[0]).addmm_(h0.expand(K, H), W4h)  # step 0's input is not fed back
    Wr = W4h if r == 1 else torch.addmm(W4h, Wo, W4x, alpha=1 - r)  # (H,4H): the state's and the fed-back output's
    Hs[0] = h0
    gs, rzs, rs, zs, nxs, nhs, ns, hs = w.gs, w.rzs, w.rs, w.zs, w.nxs, w.nhs, w.ns, w.hs
    for t in range(S):
        if t:
            gs[t].addmm_(hs[t], Wr)
        rzs[t].sigmoid_()
        torch.addcmul(nxs[t], rs[t], nhs[t], out=ns[t]).tanh_()
        torch.lerp(ns[t], hs[t], zs[t], out=hs[t + 1])  # (1-z)·n + z·h
    torch.addmm(bo, Hs[1:].view(S * K, H), Wo, out=Y.view(S * K, N))
    if S > 1:  # the inputs as eq. (7) made them: (1-r)·y(t-1) + r·x_d(t) (+ noise)
        Xs[1:].add_(Y[:-1], alpha=1 - r)
    Xs[0] = x0
    return Xs, G, Nn, Hs, Y


@torch.no_grad()
def backward(W4x, W4h, Wo, Xs, G, Nn, Hs, dY, r: float, ws: Workspace | None = None):
    """∂L/∂ of forward's effective matrices, given dY = ∂L/∂Y (S,K,N).

    The gate derivatives are computed for all steps at once; the loop then carries only
    ∂L/∂h back in time: dh(t) = dY(t) W_oᵀ + [dgates(t+1), dh(t+1)⊙z(t+1)] M, with
    M = [(1-r)·W4xᵀ W_oᵀ + W4hᵀ ; I] (the fed-back output of eq. (7) and the state), and
    [dgates, dh⊙z](t) = dh(t) ⊙ coef(t): one matmul and one multiply per step.
    """
    S, K, N = Xs.shape
    H = Nn.shape[2]
    w = (ws or Workspace()).get(S, K, N, H, Xs.dtype, Xs.device).for_backward()
    R, Z, A, Hp = G[..., :H], G[..., H: 2 * H], G[..., 3 * H:], Hs[:-1]
    coef, Dc = w.coef, w.Dc
    cA = torch.mul(Nn, Nn, out=coef[:, :, 2]).neg_().add_(1).mul_(1 - Z)  # ∂h'/∂(pre-activation of n)
    torch.mul(cA, R, out=coef[:, :, 3])
    torch.mul(coef[:, :, 3], A, out=coef[:, :, 0]).mul_(1 - R)
    torch.sub(Hp, Nn, out=coef[:, :, 1]).mul_(Z).mul_(1 - Z)
    coef[:, :, 4] = Z
    torch.mm(dY.reshape(S * K, N), Wo.T, out=w.DYo.view(S * K, H))
    M = torch.cat([torch.addmm(W4h.T, W4x.T, Wo.T, alpha=1 - r), w.eye], 0)  # (5H,H)
    dcs, d5s, cs, dyos, dyo1s = w.dcs, w.d5s, w.cs, w.dyos, w.dyo1s
    torch.mul(dyo1s[S - 1], cs[S - 1], out=d5s[S - 1])
    for t in range(S - 2, -1, -1):
        dyos[t].addmm_(dcs[t + 1], M)  # dh(t), in place of its output share
        torch.mul(dyo1s[t], cs[t], out=d5s[t])
    dh0 = (Dc[0] @ torch.cat([W4h.T, w.eye], 0)).sum(0)  # h0 enters step 0 through W4h and z·h
    Dg = Dc.view(S * K, 5 * H)[:, : 4 * H]
    dYt = dY.reshape(S * K, N).clone()
    if r != 1 and S > 1:  # y(t) is part of step t+1's input
        dYt[: (S - 1) * K].addmm_(Dg[K:], W4x.T, alpha=1 - r)
    fH = Hs.view((S + 1) * K, H)
    return (Xs.view(S * K, N).T @ Dg, fH[: S * K].T @ Dg, Dc[..., : 4 * H].sum(0), fH[K:].T @ dYt, dYt.sum(0), dh0)


def loss_weights(X: torch.Tensor, lengths: torch.Tensor, floor: float) -> torch.Tensor:
    """(K,N) w = 1/(std + floor)² per primitive and joint over its real frames, mean 1.

    The loss is then each joint's error relative to how much it moves: a nod's one
    moving joint counts as much as a wave's three, and a still joint (std 0) must stay
    within about `floor` (docs/rnnpb.md)."""
    std = torch.stack([X[k, : int(n)].std(0, unbiased=False) for k, n in enumerate(lengths)])
    w = 1.0 / (std + floor) ** 2
    return w / w.mean()


def variance_targets(X: torch.Tensor, lengths: torch.Tensor, moving: float = 0.01):
    """(K,N) variance of each primitive's joints over frames 1.. of its take (what a rollout
    predicts), and (K,N) 1/(number of moving joints) on joints whose std exceeds `moving`
    (scaled units: 1 % of the range, the fidelity report's cut), 0 elsewhere."""
    v = torch.stack([X[k, 1: int(n)].var(0, unbiased=False) for k, n in enumerate(lengths)])
    mv = (v.sqrt() > moving).to(X.dtype)
    return v, mv / mv.sum().clamp(min=1)


def _variance_grad(Y, valid, var_t, w_mv, weight: float, eps: float = 1e-6):
    """(L_v, ∂L_v/∂Y) of L_v = weight · Σ_kj w_mv·log²((var(y)+ε)/(var_t+ε)), the variance of
    the prediction over each primitive's valid steps (S,K,N) against its take's: a rollout
    that falls to a fixed point has var(y) → 0 however small its mean error."""
    n = valid.sum(0).clamp(min=1)  # (K,1)
    m = (Y * valid).sum(0) / n
    d = (Y - m) * valid
    var_g = (d * d).sum(0) / n
    lr = torch.log((var_g + eps) / (var_t + eps))
    L = weight * float((w_mv * lr * lr).sum())
    return L, (weight * w_mv * 2 * lr / (var_g + eps) * 2 / n) * d  # the mean's share sums to 0


def bptt(model: GRUPB, X, wmask, u, r: float, noise=None, need_weight_grads: bool = True, var_loss=None,
         ws: Workspace | None = None):
    """Forward + backward of L = ½ Σ wmask·e² for the padded batch X (K,T,N).

    wmask (S,K,N): loss weight × step mask / number of valid steps; u (K,P) or (K,1,P) PB
    internal values (requires_grad for the PB gradient). Gradients land in .grad of the
    model's parameters (if need_weight_grads) and of u. var_loss = (weight, var_t, w_mv) adds
    the rollout-variance term of `_variance_grad`; ws the buffers to reuse (a trainer keeps one).
    Returns (L, sse_k (K,) unweighted).
    """
    u2 = u.reshape(u.shape[0], -1)
    with torch.no_grad():
        pbo = model.pb_output(u2)
        W4x, W4h, bias, Wo, bo, h0 = effective(model, pbo)
    ws = ws or Workspace()
    Xs, G, Nn, Hs, Y = forward(W4x, W4h, bias, Wo, bo, h0, X, r, noise, ws)
    e = Y - X.transpose(0, 1)[1:]
    we = e * wmask
    L = 0.5 * float((we * e).sum())
    sse_k = ((e * e) * (wmask > 0)).sum((0, 2))
    if var_loss is not None and var_loss[0] > 0:
        Lv, dv = _variance_grad(Y, (wmask[..., :1] > 0).to(Y.dtype), var_loss[1], var_loss[2], var_loss[0])
        L, we = L + Lv, we + dv
    grads = backward(W4x, W4h, Wo, Xs, G, Nn, Hs, we, r, ws)
    _effective_grads(model, pbo, u, grads, need_weight_grads)
    return L, sse_k


def _accumulate(t: torch.Tensor, g: torch.Tensor) -> None:
    """.grad += g, as autograd would (the caller zeroes the gradients between iterations)."""
    if t.grad is None:
        t.grad = g.reshape(t.shape).clone()
    else:
        t.grad += g.reshape(t.shape)


@torch.no_grad()
def _effective_grads(model: GRUPB, pbo, u, grads, need_weight_grads: bool) -> None:
    """Carry ∂L/∂(effective matrices) back through `effective` and eq. (1) to the parameters
    and u: the chain rule of those few ops written out (an autograd graph for them cost about
    a tenth of an iteration). Checked against autograd with tests/test_rnnpb_gru.py."""
    m, H = model, model.H
    dW4x, dW4h, dbias, dWo, dbo, dh0 = grads
    sd, mu = m.x_scale, m.x_mean
    dgp = dbias[:, : 3 * H]  # (K,3H): gp = pbo W_p + b − (μ/σ) W_x
    dpbo = dgp @ m.W_p.T
    _accumulate(u, dpbo * (m.cfg.alpha_pb * pbo * (1 - pbo)))  # eq. (1): pbo = sigmoid(α_pb·u)
    if not need_weight_grads:  # recognition: only the PB moves
        return
    db = dgp.sum(0)
    _accumulate(m.W_x, dW4x[:, : 3 * H] / sd[:, None] - (mu / sd)[:, None] * db[None, :])
    _accumulate(m.W_p, pbo.T @ dgp)
    _accumulate(m.b, db)
    _accumulate(m.W_h, torch.cat([dW4h[:, : 2 * H], dW4h[:, 3 * H:]], 1))
    _accumulate(m.b_hn, dbias[:, 3 * H:].sum(0))
    _accumulate(m.W_o, dWo * sd[None, :])
    _accumulate(m.b_o, dbo * sd)
    _accumulate(m.h0, dh0)


@torch.no_grad()
def one_step_sse(model: GRUPB, X: torch.Tensor, pbo: torch.Tensor, burn_in: int = 0, r: float = 1.0) -> torch.Tensor:
    """(B,) squared prediction error of the window X (T,N) under each of B PB outputs pbo (B,P)
    at once (recognition's batched scoring), the input mixed by eq. (7) with teacher ratio r
    (1 = one-step, teacher forced). Steps < burn_in are left out."""
    B = pbo.shape[0]
    Xb = X[None].expand(B, -1, -1).contiguous()
    W4x, W4h, bias, Wo, bo, h0 = effective(model, pbo)
    _, _, _, _, Y = forward(W4x, W4h, bias, Wo, bo, h0, Xb, r)
    e = (Y - Xb.transpose(0, 1)[1:])[burn_in:]
    return (e * e).sum((0, 2))
