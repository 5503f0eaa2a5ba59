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


@torch.no_grad()
def forward(W4x, W4h, bias, Wo, bo, h0, X, r: float, noise=None):
    """Forward pass, time-major. X (K,T,N) teacher, r the teacher ratio of eq. (7) for this
    iteration (one value for all steps), noise (K,S,N) or None. Per step: the input (one op),
    the gates (two matmuls into one buffer), two nonlinearities, the state blend, the output.
    Returns the buffers the backward pass needs: Xs (S,K,N) inputs, G (S,K,4H) gate values
    (r, z after the sigmoid; n_x, n_h pre-activations), Nn (S,K,H), Hs (S+1,K,H) with Hs[0] = h0,
    and Y (S,K,N)."""
    K, T, N = X.shape
    S, H, dt = T - 1, h0.shape[0], X.dtype
    Xt = X.transpose(0, 1)
    C = r * Xt[:S]  # the teacher's share of eq. (7) (+ noise), known up front
    if noise is not None:
        C = C + noise.transpose(0, 1)
    Xs = torch.empty(S, K, N, dtype=dt, device=X.device)
    G = torch.empty(S, K, 4 * H, dtype=dt, device=X.device)
    Nn = torch.empty(S, K, H, dtype=dt, device=X.device)
    Hs = torch.empty(S + 1, K, H, dtype=dt, device=X.device)
    Hs[0] = h0
    Xs[0] = Xt[0] if noise is None else Xt[0] + noise[:, 0]  # step 0 starts from the take's first frame
    if r == 1:  # teacher forcing: every input is known, so their gate terms are one matmul
        Xs[1:] = C[1:]
        torch.add(Xs @ W4x, bias, out=G)
    y = None
    for t in range(S):
        if r == 1:
            g = G[t].addmm_(Hs[t], W4h)
        else:
            if t > 0:
                torch.add(C[t], y, alpha=1 - r, out=Xs[t])  # eq. (7): (1-r)·y(t-1) + r·x_d(t) (+ noise)
            g = torch.addmm(bias, Xs[t], W4x, out=G[t]).addmm_(Hs[t], W4h)
        rz = g[:, : 2 * H].sigmoid_()
        n = torch.addcmul(g[:, 2 * H: 3 * H], rz[:, :H], g[:, 3 * H:], out=Nn[t]).tanh_()
        h = torch.lerp(n, Hs[t], rz[:, H:], out=Hs[t + 1])  # (1-z)·n + z·h
        if r != 1:
            y = torch.addmm(bo, h, Wo)
    Y = Hs[1:] @ Wo + bo
    return Xs, G, Nn, Hs, Y


@torch.no_grad()
def backward(W4x, W4h, Wo, Xs, G, Nn, Hs, dY, r: float):
    """∂L/∂ of forward's effective matrices, given dY = ∂L/∂Y (S,K,N).

    The gate derivatives are computed for all steps at once; the loop then carries only
    ∂L/∂h back in time: dh(t) = dY(t) W_oᵀ + [dgates(t+1), dh(t+1)⊙z(t+1)] M, with
    M = [(1-r)·W4xᵀ W_oᵀ + W4hᵀ ; I] (the fed-back output of eq. (7) and the state), and
    [dgates, dh⊙z](t) = dh(t) ⊙ coef(t): one matmul and one multiply per step.
    """
    S, K, N = Xs.shape
    H = Nn.shape[2]
    dt, dev = Xs.dtype, Xs.device
    R, Z, A, Hp = G[..., :H], G[..., H: 2 * H], G[..., 3 * H:], Hs[:-1]
    cA = (1 - Z) * (1 - Nn * Nn)  # ∂h'/∂(pre-activation of n)
    coef = torch.stack([cA * A * R * (1 - R), (Hp - Nn) * Z * (1 - Z), cA, cA * R, Z], 2)  # (S,K,5,H)
    DYo = dY @ Wo.T  # (S,K,H)
    eye = torch.eye(H, dtype=dt, device=dev)
    M = torch.cat([(1 - r) * (W4x.T @ Wo.T) + W4h.T, eye], 0).contiguous()  # (5H,H)
    Dc = torch.empty(S, K, 5 * H, dtype=dt, device=dev)
    D5 = Dc.view(S, K, 5, H)
    torch.mul(DYo[S - 1].unsqueeze(1), coef[S - 1], out=D5[S - 1])
    for t in range(S - 2, -1, -1):
        torch.mul(torch.addmm(DYo[t], Dc[t + 1], M).unsqueeze(1), coef[t], out=D5[t])
    dh0 = (Dc[0] @ torch.cat([W4h.T, eye], 0)).sum(0)  # h0 enters step 0 through W4h and z·h
    Dg = Dc[..., : 4 * H]

    def flat(T_):
        return T_.reshape(S * K, -1)

    dYt = dY.clone()
    if r != 1:
        dYt[:-1] += (1 - r) * (Dg[1:] @ W4x.T)  # y(t) is part of step t+1's input
    return (flat(Xs).T @ flat(Dg), flat(Hp).T @ flat(Dg), Dg.sum(0), flat(Hs[1:]).T @ flat(dYt), flat(dYt).sum(0),
            dh0)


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


def bptt(model: GRUPB, X, wmask, u, r: float, noise=None, need_weight_grads: bool = True, var_loss=None):
    """Forward + backward of L = ½ Σ wmask·e² for the padded batch X (K,T,N).

    wmask (S,K,N): loss weight × step mask / number of valid steps; u (K,P) or (K,1,P) PB
    internal values (requires_grad for the PB gradient). Gradients land in .grad of the
    model's parameters (if need_weight_grads) and of u. var_loss = (weight, var_t, w_mv) adds
    the rollout-variance term of `_variance_grad`. Returns (L, sse_k (K,) unweighted).
    """
    u2 = u.reshape(u.shape[0], -1)
    with torch.enable_grad():
        eff = effective(model, model.pb_output(u2))
    W4x, W4h, bias, Wo, bo, h0 = (t.detach() for t in eff)
    Xs, G, Nn, Hs, Y = forward(W4x, W4h, bias, Wo, bo, h0, X, r, noise)
    e = Y - X.transpose(0, 1)[1:]
    we = e * wmask
    L = 0.5 * float((we * e).sum())
    sse_k = ((e * e) * (wmask > 0)).sum((0, 2))
    if var_loss is not None and var_loss[0] > 0:
        Lv, dv = _variance_grad(Y, (wmask[..., :1] > 0).to(Y.dtype), var_loss[1], var_loss[2], var_loss[0])
        L, we = L + Lv, we + dv
    grads = backward(W4x, W4h, Wo, Xs, G, Nn, Hs, we, r)
    if need_weight_grads:
        torch.autograd.backward(eff, grads)
    else:  # recognition: only the PB moves
        torch.autograd.backward(eff[2], grads[2], inputs=[u])
    return L, sse_k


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
