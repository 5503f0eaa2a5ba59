"""The RNNPB network of Kuremoto et al., eqs.(1)-(4), as a plain torch module.

Shapes: K sequences (primitives or recognition hypotheses), S prediction
steps, N joints, H hidden, M context, P PB nodes. Row vectors times weight
matrices, as the paper writes them (z_h = x v_i + ...).

Choices the paper leaves open (docs/rnnpb.md): biases on hidden / output /
context nodes; the initial context is f(c0) with c0 one learned vector shared
by all primitives, so that only the PB tells primitives apart; the PB output
is sigmoid(α_pb·u) of the internal value u.

This module's `forward` is the autograd reference; training uses the
hand-written BPTT in train.py (same maths, checked against this in tests).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from palro_svc.rnnpb.config import RNNPBConfig

PARAM_NAMES = ("v_i", "v_pb", "v_c", "b_h", "w_o", "b_o", "w_c", "b_c", "c0")
# Fixed (not learned) per-joint input/output normalisation, see `step`: identity (0, 1) unless
# the trainer sets it from the training data (cfg.io_norm = "data").
NORM_NAMES = ("x_mean", "x_scale")


def sig(z: torch.Tensor, alpha: float) -> torch.Tensor:
    """eq.(1): f(z) = 1 / (1 + exp(-α z))."""
    return torch.sigmoid(alpha * z)


class RNNPB(nn.Module):
    weight_names = PARAM_NAMES  # what a stored model holds (GRUPB has its own)

    def __init__(self, cfg: RNNPBConfig, generator: torch.Generator | None = None):
        super().__init__()
        self.cfg = cfg
        N, H, P, M = cfg.n_in, cfg.n_hidden, cfg.n_pb, cfg.n_context
        dt = getattr(torch, cfg.dtype)

        def uni(fan_in: int, *shape: int) -> nn.Parameter:
            a = cfg.init_scale / math.sqrt(fan_in)
            return nn.Parameter((torch.rand(*shape, generator=generator, dtype=dt) * 2 - 1) * a)

        fan_h = N + P + M  # eq.(2): the hidden node sums input, PB and context
        self.v_i = uni(fan_h, N, H)  # input   -> hidden
        self.v_pb = uni(fan_h, P, H)  # PB      -> hidden
        self.v_c = uni(fan_h, M, H)  # context -> hidden
        self.w_o = uni(H, H, N)  # hidden  -> output,  eq.(3)
        self.w_c = uni(H, H, M)  # hidden  -> context, eq.(4)
        zeros = lambda n: nn.Parameter(torch.zeros(n, dtype=dt))  # noqa: E731
        self.b_h, self.b_o, self.b_c = zeros(H), zeros(N), zeros(M)
        self.c0 = zeros(M)  # internal value of the initial context: f(0) = 0.5
        if not cfg.bias:
            for p in (self.b_h, self.b_o, self.b_c):
                p.requires_grad_(False)
        if not cfg.learn_c0:
            self.c0.requires_grad_(False)
        self.register_buffer("x_mean", torch.zeros(N, dtype=dt))
        self.register_buffer("x_scale", torch.ones(N, dtype=dt))

    @torch.no_grad()
    def set_io_norm(self, mean, scale) -> None:
        """Set the fixed joint normalisation: the hidden layer sees (x - mean)/scale and the
        output layer predicts (y - mean)/scale. A reparameterisation of eqs.(2)-(3), not a new
        function: v_i/scale and w_o·scale (and the biases) are the paper's weights."""
        self.x_mean.copy_(torch.as_tensor(mean, dtype=self.x_mean.dtype))
        self.x_scale.copy_(torch.as_tensor(scale, dtype=self.x_scale.dtype))

    def initial_context(self, K: int) -> torch.Tensor:
        """(K, M) context output fed into step 0."""
        return sig(self.c0, self.cfg.alpha).expand(K, -1)

    def pb_output(self, u: torch.Tensor) -> torch.Tensor:
        """PB internal value u -> PB node output, eq.(1) with α_pb."""
        return sig(u, self.cfg.alpha_pb)

    def step(self, x: torch.Tensor, pb: torch.Tensor, c: torch.Tensor):
        """One time step. x (K,N) input, pb (K,P) PB output, c (K,M) context.

        Returns y (K,N) = prediction of the next pose, eq.(3), and the next
        context f(z_c), eq.(4).
        """
        a = self.cfg.alpha
        xn = (x - self.x_mean) / self.x_scale  # fixed normalisation (identity by default)
        z_h = xn @ self.v_i + pb @ self.v_pb + c @ self.v_c + self.b_h  # eq.(2)  (K,H)
        u_h = sig(z_h, a)
        y = (u_h @ self.w_o + self.b_o) * self.x_scale + self.x_mean  # eq.(3), linear output  (K,N)
        c_next = sig(u_h @ self.w_c + self.b_c, a)  # eq.(4)  (K,M)
        return y, c_next

    def forward(self, x_d: torch.Tensor, pb: torch.Tensor, r=1.0, noise: torch.Tensor | None = None):
        """Run S = T-1 steps along the teacher x_d (K,T,N) with PB outputs pb
        (K,S,P) or (K,1,P), mixing input by eq.(7):

            input(0) = x_d(0);  input(t) = (1-r_t)·y(t-1) + r_t·x_d(t)

        where y(t-1) is the network's own prediction of x_d(t). r is a float
        or a (S,) tensor; r=1 is teacher forcing, r=0 closed loop. `noise`
        (K,S,N) is added to the mixed input (training noise injection). Returns y (K,S,N), the
        predictions of x_d[:, 1:].
        """
        K, T, _ = x_d.shape
        S = T - 1
        r = torch.as_tensor(r, dtype=x_d.dtype).expand(S)
        teach = x_d[:, :S]
        c = self.initial_context(K)
        ys = []
        y = None
        for t in range(S):
            x = teach[:, t] if t == 0 else (1 - r[t]) * y + r[t] * teach[:, t]
            if noise is not None:
                x = x + noise[:, t]
            y, c = self.step(x, pb[:, min(t, pb.shape[1] - 1)], c)
            ys.append(y)
        return torch.stack(ys, 1)


def build_model(cfg: RNNPBConfig, generator: torch.Generator | None = None) -> nn.Module:
    """The network cfg.cell names: the GRU-PB (default) or the paper's Elman RNNPB."""
    from palro_svc.rnnpb.gru import GRUPB

    return GRUPB(cfg, generator) if cfg.cell == "gru" else RNNPB(cfg, generator)
