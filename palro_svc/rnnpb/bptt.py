"""Hand-written backpropagation through time for the Elman RNNPB (eqs. (1)-(4), (7)).

The paper's network is small (tens of units), so the cost of a training
iteration is per-op overhead, not flops: this forward/backward pair runs each
time step as one or two fused matmuls and is checked against autograd and
finite differences in tests/test_rnnpb_core.py.

Layout: tensors inside are time-major (S,K,·) so that each step reads a
contiguous slice. Two forward and two backward helpers, one pair for teacher
forcing (r = 1 at every step: the input is known up front, so eq. (2)'s input
term is one matmul for all steps) and one for the closed loop (eq. (7) feeds
the output back, so each step waits for the previous one).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from palro_svc.rnnpb.model import PARAM_NAMES, RNNPB


def step_mask(lengths: torch.Tensor, S: int) -> torch.Tensor:
    """(K, S) 1.0 where step t predicts a real frame (t < T_k - 1)."""
    return (torch.arange(S, device=lengths.device)[None, :] < (lengths[:, None] - 1)).to(torch.get_default_dtype())


@dataclass
class _Pass:
    """What the forward pass keeps for the backward pass (time-major)."""

    p: dict  # effective weights (joint normalisation folded in)
    Hs: torch.Tensor  # (S,K,H) hidden outputs
    Cs: torch.Tensor  # (S,K,M) context outputs
    Y: torch.Tensor  # (S,K,N) outputs
    Xin: torch.Tensor  # (S,K,N) the inputs actually fed (after eq. (7) and noise)
    pbo: torch.Tensor  # (S|1,K,P) PB outputs
    c_init: torch.Tensor  # (K,M) initial context
    W: torch.Tensor | None = None  # closed loop: (H, N+M) output and context weights side by side


def _effective_weights(model: RNNPB):
    """Fold the fixed joint normalisation (model.step) into the weights, so the
    loops run eqs. (2)-(4) in scaled units unchanged; gradients map back at the end."""
    p = {n: getattr(model, n).detach() for n in PARAM_NAMES}
    mu, sd = model.x_mean, model.x_scale
    v_i, w_o, b_o = p["v_i"], p["w_o"], p["b_o"]
    p["v_i"], p["w_o"], p["b_o"] = v_i / sd[:, None], w_o * sd, b_o * sd + mu
    h_shift = (mu / sd) @ v_i  # (H,) the input mean's share of eq. (2)
    return p, h_shift


def _forward_teacher_forced(p, teach, nz, Zpb, c_init, a):
    """eqs. (2)-(4) with the teacher as input at every step (r = 1)."""
    if nz is not None:
        teach = teach + nz
    Zpre = (teach @ p["v_i"] + Zpb).contiguous()  # (S,K,H) input+PB terms of eq. (2), one matmul
    Hs, Cs, c = [], [], c_init
    for t in range(teach.shape[0]):
        # α is folded into addmm (beta=α, alpha=α): one op per step saved
        h = torch.addmm(Zpre[t], c, p["v_c"], beta=a, alpha=a).sigmoid_()  # eq. (2) then eq. (1)
        c = torch.addmm(p["b_c"], h, p["w_c"], beta=a, alpha=a).sigmoid_()  # eq. (4)
        Hs.append(h)
        Cs.append(c)
    Hs = torch.stack(Hs)  # (S,K,H)
    Y = Hs @ p["w_o"] + p["b_o"]  # (S,K,N) eq. (3) for all steps at once
    return Hs, torch.stack(Cs), Y, teach


def _forward_closed_loop(p, teach, nz, Zpb, c_init, r, a, N):
    """eqs. (2)-(4) with eq. (7)'s input: (1 - r)·y(t-1) + r·x_d(t)."""
    W = torch.cat([p["w_o"], p["w_c"]], 1)  # (H, N+M): output and context in one matmul
    bW = torch.cat([p["b_o"], p["b_c"]])
    xs, ys, Hs, Cs = [], [], [], []
    y, c = None, c_init
    for t in range(teach.shape[0]):
        x = teach[0] if t == 0 else torch.lerp(y, teach[t], r[t])  # eq. (7)
        if nz is not None:  # noise on the fed-back part too: the rollout learns to pull back to the take
            x = x + nz[t]
        zh = torch.addmm(Zpb[min(t, Zpb.shape[0] - 1)], x, p["v_i"])
        h = torch.addmm(zh, c, p["v_c"], beta=a, alpha=a).sigmoid_()  # eq. (2) then eq. (1)
        oc = torch.addmm(bW, h, W)  # eq. (3) and the pre-activation of eq. (4)
        y, c = oc[:, :N], (a * oc[:, N:]).sigmoid_()  # eq. (4)
        xs.append(x)
        ys.append(y)
        Hs.append(h)
        Cs.append(c)
    return torch.stack(Hs), torch.stack(Cs), torch.stack(ys), torch.stack(xs), W


def _var_loss_grad(Y, D, m, var_loss, var_loss_norm):
    """The anti-collapse term and its ∂/∂y (docs/rnnpb.md): per primitive and
    joint, match the rollout's temporal variance to the teacher's."""
    Sk = m.sum(0)[:, None]  # (K,1) real steps
    mw = m[..., None]
    yc = (Y - (Y * mw).sum(0) / Sk) * mw  # (S,K,N) centred, padding zeroed
    dc_ = (D - (D * mw).sum(0) / Sk) * mw
    var_y, var_d = (yc * yc).sum(0) / Sk, (dc_ * dc_).sum(0) / Sk  # (K,N)
    w = 1.0 / (var_d + 1e-4) ** 2 if var_loss_norm else torch.ones_like(var_d)
    diff = var_y - var_d
    L = var_loss * (w * diff * diff).sum()
    return L, (var_loss * w * 2 * diff * 2 / Sk) * yc  # Σ_t yc = 0, so the mean's path drops out


def _backward_teacher_forced(f: _Pass, dY, dsh, dsc):
    """∂L/∂(pre-activations) of eqs. (2) and (4), t = S-1 … 0, teacher forced."""
    S = dY.shape[0]
    DYo = (dY @ f.p["w_o"].T).contiguous()  # (S,K,H) output part of ∂L/∂h, all steps at once
    wcT, vcT = f.p["w_c"].T.contiguous(), f.p["v_c"].T.contiguous()
    dc = torch.zeros_like(f.c_init)  # ∂L/∂(context output of step t), arriving from step t+1
    dZh, dZc = [None] * S, [None] * S
    for t in range(S - 1, -1, -1):
        dzc = dc * dsc[t]  # through eq. (4)
        dzh = torch.addmm(DYo[t], dzc, wcT).mul_(dsh[t])  # through eqs. (3), (4) into eq. (2)
        dc = dzh @ vcT  # into the previous context
        dZh[t], dZc[t] = dzh, dzc
    return torch.stack(dZh), torch.stack(dZc), dY, dc


def _backward_closed_loop(f: _Pass, dY, dsh, dsc, r, N):
    """The same in closed loop: y(t) also reaches step t+1's input by eq. (7)."""
    S = dY.shape[0]
    WT = f.W.T.contiguous()  # (N+M, H)
    VT = torch.cat([f.p["v_i"], f.p["v_c"]], 0).T.contiguous()  # (H, N+M)
    dc = torch.zeros_like(f.c_init)
    dyfb = torch.zeros_like(dY[0])  # ∂L/∂y_t through the next step's input (eq. (7) feedback)
    dZh, dZc, dys = [None] * S, [None] * S, [None] * S
    for t in range(S - 1, -1, -1):
        dy = dY[t] + dyfb
        dzc = dc * dsc[t]
        dzh = (torch.cat([dy, dzc], 1) @ WT).mul_(dsh[t])
        dxc = dzh @ VT
        dc = dxc[:, N:]
        if t > 0:
            dyfb = (1 - r[t]) * dxc[:, :N]  # eq. (7): x(t) = (1 - r)·y(t-1) + r·x_d(t)
        dZh[t], dZc[t], dys[t] = dzh, dzc, dy
    return torch.stack(dZh), torch.stack(dZc), torch.stack(dys), dc


def _weight_grads(f: _Pass, dZh, dZc, dYt, dc, model: RNNPB, a):
    S, K = dZh.shape[:2]
    mu, sd = model.x_mean, model.x_scale
    Cin = torch.cat([f.c_init[None], f.Cs[:-1]], 0)  # (S,K,M) context fed into each step

    def flat(A):  # flatten (t,k) into one matmul dimension
        return A.reshape(S * K, -1)

    gz = flat(dZh)
    return {
        "v_i": flat((f.Xin - mu) / sd).T @ gz,
        "v_c": flat(Cin).T @ gz,
        "v_pb": flat(f.pbo.expand(S, K, -1)).T @ gz,
        "b_h": gz.sum(0),
        "w_o": (flat(f.Hs).T @ flat(dYt)) * sd,
        "b_o": flat(dYt).sum(0) * sd,
        "w_c": flat(f.Hs).T @ flat(dZc),
        "b_c": flat(dZc).sum(0),
        "c0": (dc * a * f.c_init * (1 - f.c_init)).sum(0),
    }


@torch.no_grad()
def bptt(model: RNNPB, X: torch.Tensor, mask: torch.Tensor, u: torch.Tensor, r: torch.Tensor,
         noise: torch.Tensor | None = None, need_weight_grads: bool = True, var_loss: float = 0.0,
         var_loss_norm: bool = False):
    """Forward + backward through time for a padded batch.

    X (K,T,N) teacher, mask (K,S), u (K,S,P) or (K,1,P) PB internal values,
    r (S,) teacher ratio of eq. (7) per step, noise (K,S,N) added to the input after eq. (7).
    Returns (L, sse_k (K,), grads {name: tensor} of L or None, g_u = ∂L/∂u).
    var_loss λ > 0 adds the anti-collapse term (docs/rnnpb.md, "Known gap")
      L_var = λ Σ_k Σ_j w_kj (var_t y_kj − var_t x_d,kj)²   over each primitive's real steps,
    w_kj = 1 or, with var_loss_norm, 1/(var_t x_d,kj + 1e-4)² (relative mismatch; 1e-4 = std 0.01
    floor); L then includes it, sse_k does not.
    """
    cfg = model.cfg
    a, apb = cfg.alpha, cfg.alpha_pb
    K, T, N = X.shape
    S = T - 1
    p, h_shift = _effective_weights(model)
    Xt = X.transpose(0, 1)  # (T,K,N)
    teach = Xt[:S]  # (S,K,N)
    nz = None if noise is None else noise.transpose(0, 1)  # (S,K,N) added to the whole input
    D = Xt[1:]  # (S,K,N) targets: the next frame
    m = mask.T.contiguous()  # (S,K)
    pbo = torch.sigmoid(apb * u).transpose(0, 1)  # (S|1,K,P) PB output, eq. (1) with α_pb
    Zpb = pbo @ p["v_pb"] + (p["b_h"] - h_shift)  # (S|1,K,H) PB and bias terms of eq. (2)
    c_init = torch.sigmoid(a * p["c0"]).expand(K, -1)  # (K,M)
    teacher_forced = bool(torch.all(r[1:] == 1.0))

    if teacher_forced:
        Hs, Cs, Y, Xin = _forward_teacher_forced(p, teach, nz, Zpb, c_init, a)
        f = _Pass(p, Hs, Cs, Y, Xin, pbo, c_init)
    else:
        Hs, Cs, Y, Xin, W = _forward_closed_loop(p, teach, nz, Zpb, c_init, r, a, N)
        f = _Pass(p, Hs, Cs, Y, Xin, pbo, c_init, W)
    e = (Y - D) * m[..., None]  # (S,K,N)
    n_valid = m.sum()
    sse_k = (e * e).sum((0, 2))  # (K,)
    L = 0.5 * sse_k.sum() / n_valid

    dY = e / n_valid  # ∂L/∂y  (S,K,N)
    if var_loss > 0:
        L_var, dY_var = _var_loss_grad(Y, D, m, var_loss, var_loss_norm)
        L, dY = L + L_var, dY + dY_var
    dsh = a * Hs * (1 - Hs)  # α·f(1-f): derivative of eq. (1), hidden  (S,K,H)
    dsc = a * Cs * (1 - Cs)  # same for context  (S,K,M)
    if teacher_forced:
        dZh, dZc, dYt, dc = _backward_teacher_forced(f, dY, dsh, dsc)
    else:
        dZh, dZc, dYt, dc = _backward_closed_loop(f, dY, dsh, dsc, r, N)
    # gradient w.r.t. the PB internal value u: dZh -> PB output -> u
    if u.shape[1] == 1:
        g_pbo = dZh.sum(0, keepdim=True) @ p["v_pb"].T  # (1,K,P): a tied PB sums all steps
    else:
        g_pbo = dZh @ p["v_pb"].T  # (S,K,P)
    g_u = (g_pbo * apb * pbo * (1 - pbo)).transpose(0, 1)  # back to (K,S|1,P)
    grads = _weight_grads(f, dZh, dZc, dYt, dc, model, a) if need_weight_grads else None
    return L, sse_k, grads, g_u
