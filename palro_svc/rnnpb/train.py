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
from typing import Callable

import numpy as np
import torch

from palro_svc.rnnpb.config import RNNPBConfig, incremental_iters, make_config, stored_config
from palro_svc.rnnpb.data import pad_sequences
from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.rnnpb.fidelity import PHASE_MIN, VAR_BAND, fidelity
from palro_svc.rnnpb.bptt import bptt, step_mask
from palro_svc.rnnpb.model import PARAM_NAMES, RNNPB
from palro_svc.rnnpb import gru, recognize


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

    def __init__(self, cfg: RNNPBConfig, sequences, names=None, device: str | torch.device = "cpu", base=None,
                 new_pb: str = "free"):
        """base: a TrainedRNNPB (GRU) whose primitives are the first len(base.names) sequences: training
        starts from its weights and PBs instead of from scratch (`extend`); new_pb: where the new
        primitives' PBs start, "free" (the best free point, `_free_pb_start`) or "centre" (random
        near the centre, as a primitive trained from scratch)."""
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
        self.gru = cfg.cell == "gru"
        self.model = (gru.GRUPB if self.gru else RNNPB)(cfg, generator=self.gen).to(self.device)
        if cfg.io_norm == "data" or self.gru:  # per-joint mean / std over all real frames (see docs/rnnpb.md)
            valid = torch.cat([self.X[k, : int(n)] for k, n in enumerate(self.lengths)])
            self.model.set_io_norm(valid.mean(0), valid.std(0, unbiased=False).clamp(min=cfg.io_norm_floor))
        S_u = T - 1 if cfg.pb_time_varying and not self.gru else 1
        self.u = (torch.randn(K, 1, cfg.n_pb, generator=self.gen, dtype=self.dtype) * cfg.pb_init_std
                  ).expand(K, S_u, cfg.n_pb).clone().to(self.device)  # (K,S|1,P), constant over t at start
        self.du = torch.zeros_like(self.u)
        if base is not None:
            self._start_from(base, new_pb)
        if self.gru:  # Adam on the weights and on the PB (docs/rnnpb.md); loss weighted per primitive and joint
            self.u.requires_grad_(True)
            self.params = list(self.model.parameters())
            # foreach: one multi-tensor update instead of one per parameter (same numbers, ~5 % of an iteration)
            self.opt = torch.optim.Adam([{"params": self.params, "lr": cfg.gru_lr}, {"params": [self.u], "lr": cfg.pb_lr}],
                                        foreach=True)
            w = gru.loss_weights(self.X, self.lengths, cfg.gru_loss_floor)  # (K,N)
            self.wmask = (self.mask[..., None] * w[:, None, :] / self.mask.sum()).transpose(0, 1).contiguous()
            self.wmask0 = self.wmask  # (S,K,N) the weights of before the finishing check's
            self.var_t, self.var_w = gru.variance_targets(self.X, self.lengths)
            self.ws, self.ws_score = gru.Workspace(), gru.Workspace()  # BPTT's buffers, made once (gru.Workspace)
        else:
            self.params = [getattr(self.model, n) for n in PARAM_NAMES if getattr(self.model, n).requires_grad]
            self.opt = torch.optim.Adam(self.params, lr=cfg.adam_lr) if cfg.optimizer == "adam" else None
        self.iteration = 0
        self.curve: list[tuple[int, float]] = []
        self.best: dict | None = None  # closed-loop selection (gru_select_every): score, iteration, weights, u
        self.score_log: list[tuple[int, int, float]] = []  # (iteration, primitive × r on target, margin) per check
        self.extra_iters = 0  # iterations granted past max_iters by the finishing check (_finish_check)
        self.finish_log: list[dict] = []  # what the finishing check saw and did, one entry per check
        self._reseeded: set[str] = set()  # primitives whose PB the finishing check moved (once each)

    @torch.no_grad()
    def _start_from(self, base, new_pb: str = "free") -> None:
        """Weights and the old primitives' PBs from the trained model `base`; the new ones start at
        the best free PB point (new_pb "free") or keep the random start near the centre ("centre")."""
        c, bc = self.cfg, base.cfg
        if not self.gru or bc.cell != "gru":
            raise RNNPBError("only a GRU model (cell 'gru') can be taught more primitives; retrain the others")
        shape = ("n_in", "gru_hidden", "n_pb", "alpha_pb", "dtype")
        diff = [f"{f} {getattr(bc, f)} vs {getattr(c, f)}" for f in shape if getattr(bc, f) != getattr(c, f)]
        if diff:
            raise RNNPBError(f"the model's network differs from the config: {', '.join(diff)}")
        k_old = len(base.names)
        if k_old >= self.X.shape[0] or list(self.names[:k_old]) != list(base.names):
            raise RNNPBError("the model's primitives must come first, in order, followed by at least one new one")
        mean, scale = self.model.x_mean.clone(), self.model.x_scale.clone()
        self.model.load_state_dict({k: v.to(self.device, self.dtype) for k, v in base.model.state_dict().items()})
        self.model.renormalize(mean, scale)
        pb = base.pb.to(self.device, self.dtype).clamp(1e-4, 1 - 1e-4)
        self.u[:k_old] = (torch.log(pb / (1 - pb)) / c.alpha_pb)[:, None, :]  # eq. (1) inverted
        if new_pb == "free":
            self._free_pb_start(k_old)
        elif new_pb != "centre":
            raise RNNPBError(f"new_pb must be 'free' or 'centre', not {new_pb!r}")

    # PB outputs a new primitive may start from (per PB node), and how far from every learned PB.
    FREE_PB_LEVELS = (0.15, 0.5, 0.85)
    FREE_PB_MIN_DIST = 0.3

    @torch.no_grad()
    def _free_pb_start(self, k_old: int) -> None:
        """Start each new primitive's PB where the trained network already plays something like its
        take: of the grid FREE_PB_LEVELS^P, the points at least FREE_PB_MIN_DIST from every learned
        (and already placed new) PB are rolled out closed loop (eq. (7), r = 0) from the take's first
        frame in one batch, and the one closest to the take is the start (u by eq. (1) inverted).
        Why (issue 28): from the centre the new PB first has to travel, and on the way it passes
        the old primitives' PBs, whose motions it drags along; a free point that already moves like
        the take leaves fewer iterations to the teach-to-play path. Off the corners (0.15/0.85),
        where eq. (1)'s sigmoid still has a slope for the PB to move."""
        self._place_at_free_pb(list(range(k_old, self.X.shape[0])), list(range(k_old)))

    @torch.no_grad()
    def _place_at_free_pb(self, ks: list[int], keep: list[int]) -> None:
        """Put each PB of ks at the best free grid point (see _free_pb_start), away from the PBs of keep
        and of the ks placed before it."""
        c, m = self.cfg, self.model
        lv = torch.tensor(self.FREE_PB_LEVELS, dtype=self.dtype, device=self.device)
        grid = torch.cartesian_prod(*([lv] * c.n_pb)).reshape(-1, c.n_pb)  # (G,P)
        taken = m.pb_output(self.u[keep, 0])  # (len(keep),P)
        for k in ks:
            far = torch.cdist(grid, taken).min(1).values >= self.FREE_PB_MIN_DIST
            cand = grid[far] if bool(far.any()) else grid
            n = int(self.lengths[k])
            X = self.X[k: k + 1, :n].expand(cand.shape[0], -1, -1).contiguous()  # (B,T,N)
            W4x, W4h, bias, Wo, bo, h0 = gru.effective(m, cand)
            Y = gru.forward(W4x, W4h, bias, Wo, bo, h0, X, 0.0)[4]  # (S,B,N)
            w = gru.loss_weights(self.X[k: k + 1], self.lengths[k: k + 1], c.gru_loss_floor)[0]  # (N,) as training
            err = (((Y - X.transpose(0, 1)[1:]) ** 2) * w).mean((0, 2))  # (B,)
            pb = cand[int(torch.argmin(err))]
            self.u[k] = (torch.log(pb / (1 - pb)) / c.alpha_pb)[None, :]
            taken = torch.cat([taken, pb[None]])

    # -- schedules ------------------------------------------------------------
    def teacher_ratio(self, it: int) -> float:
        """Training teacher ratio r of eq.(7) at iteration it (1 = teacher forcing)."""
        c = self.cfg
        q = it / c.max_iters
        if self.gru and it >= c.max_iters and self.extra_iters > 0:
            # a finishing chunk: r from gru_finish_r back to 0 over its first half, then free-running, as the
            # schedule's anneal (from a frozen rollout's fixed point, r = 0 alone sees only the mean error)
            chunk = max(1, round(c.gru_finish_chunk * c.max_iters))
            return max(0.0, c.gru_finish_r * (1.0 - 2.0 * ((it - c.max_iters) % chunk) / chunk))
        if self.gru:  # a straight ramp to the floor, held, annealed to 0, then free-running to the end
            f = c.gru_r_floor
            if q < c.gru_ramp_frac:
                return 1.0 - (1.0 - f) * q / c.gru_ramp_frac
            if f == 0 or q < c.gru_r_floor_end:
                return f
            return max(0.0, f * (1.0 - (q - c.gru_r_floor_end) / 0.25))
        if c.closed_loop == "none":
            return 1.0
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

    @property
    def end_iteration(self) -> int:
        """Where training stops: max_iters plus what the finishing check granted so far."""
        return self.cfg.max_iters + self.extra_iters

    def lr(self, it: int) -> float:
        c = self.cfg
        if self.gru and it >= c.max_iters and c.gru_finish_lr > 0 and self.extra_iters > 0:
            # a finishing chunk: the step restarts at gru_finish_lr and decays (cosine) to gru_lr_final by its end
            chunk = max(1, round(c.gru_finish_chunk * c.max_iters))
            q = min(1.0, ((it - c.max_iters) % chunk) / chunk)
            return c.gru_lr_final + 0.5 * (c.gru_finish_lr - c.gru_lr_final) * (1 + math.cos(math.pi * q))
        q = min(1.0, it / c.max_iters)
        hi, lo = (c.gru_lr, c.gru_lr_final) if self.gru else (c.adam_lr, c.adam_lr_final)
        return lo + 0.5 * (hi - lo) * (1 + math.cos(math.pi * q))

    # -- one iteration --------------------------------------------------------
    def step(self) -> tuple[int, float]:
        """One BPTT iteration over all primitives; returns (iteration, rmse before the update)."""
        if self.gru:
            return self._step_gru()
        c = self.cfg
        r = self.teacher_ratios(self.iteration)
        X, mask, u = self.X, self.mask, self.u
        noise = None
        if c.input_noise > 0:
            noise = (torch.randn(X[:, :-1].shape, generator=self.gen, dtype=self.dtype) * c.input_noise).to(self.device)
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
            self.u, self.du = pb_delta_update(self.u, -g_u * scale, self.du, mask, c)
        self.iteration += 1
        self.curve.append((self.iteration, rmse))
        return self.iteration, rmse

    def _step_gru(self) -> tuple[int, float]:
        c = self.cfg
        r = self.teacher_ratio(self.iteration)
        noise = None
        if c.gru_noise > 0:
            noise = (torch.randn(self.X[:, :-1].shape, generator=self.gen, dtype=self.dtype) * c.gru_noise).to(self.device)
        self.opt.zero_grad(set_to_none=True)
        vl = (c.gru_var_loss, self.var_t, self.var_w) if c.gru_var_loss > 0 else None
        _, sse_k = gru.bptt(self.model, self.X, self.wmask, self.u, r, noise, var_loss=vl, ws=self.ws)
        rmse = math.sqrt(float(sse_k.sum() / (self.mask.sum() * c.n_in)))
        if not math.isfinite(rmse):
            raise RNNPBError(f"training diverged at iteration {self.iteration} (rmse {rmse})")
        torch.nn.utils.clip_grad_norm_(self.params, c.grad_clip)
        f = self.lr(self.iteration) / c.gru_lr  # the PB step follows the same cosine
        self.opt.param_groups[0]["lr"], self.opt.param_groups[1]["lr"] = c.gru_lr * f, c.pb_lr * f
        self.opt.step()
        self.iteration += 1
        self.curve.append((self.iteration, rmse))
        e = c.gru_select_every
        if e > 0 and self.iteration >= c.gru_ramp_frac * c.max_iters and (
                self.iteration % e == 0 or self.iteration in (c.max_iters, self.end_iteration)):
            n_ok, margin, off = self._closed_loop_eval()
            score = (n_ok, margin)
            self.score_log.append((self.iteration, *score))
            # the latest of the snapshots with the most primitive × r on target: the margin is only
            # reported (preferring it picked a barely trained early snapshot when none was on target)
            if self.best is None or score[0] >= self.best["score"][0]:
                self.best = {"score": score, "iteration": self.iteration, "off": off,
                             "model": {n: t.detach().clone() for n, t in self.model.state_dict().items()},
                             "u": self.u.detach().clone()}
            if self.iteration == self.end_iteration and c.gru_finish_iters > 0:
                self._finish_check()
        return self.iteration, rmse

    def _finish_check(self) -> None:
        """At the end of training (max_iters, then each chunk's end): while the selected snapshot has a
        primitive × r off target and the budget (gru_finish_iters × max_iters) allows, grant one more
        chunk (gru_finish_chunk × max_iters) that replays the schedule's tail: the teacher ratio from
        gru_finish_r back to 0 over its first half, then free-running, the Adam step restarted at
        gru_finish_lr and decayed to gru_lr_final, the off-target primitives' loss weighted by
        gru_finish_weight; an off-target PB closer than gru_finish_pb_gap to another's starts again at
        the best free PB point. The closed-loop selection goes on over the chunks, so the exported
        weights are never worse (by its score) than those of max_iters. What was seen and done is in
        finish_log. Why (issue 28, docs/rnnpb.md "Off the suite"): off the suite, which primitive is
        still frozen when the schedule ends varies with the set; a fixed longer schedule costs every set."""
        c, K = self.cfg, self.X.shape[0]
        n_ok, _ = self.best["score"]
        off = [(self.names[k], r) for k, r in self.best["off"]]
        chunk = max(1, round(c.gru_finish_chunk * c.max_iters))
        budget = round(c.gru_finish_iters * c.max_iters)
        entry = {"iteration": self.iteration, "selected": self.best["iteration"], "on_target": n_ok,
                 "of": 2 * K, "off": [f"{n} r={r:g}" for n, r in off]}
        if n_ok >= 2 * K or self.extra_iters + chunk > budget:
            entry["action"] = "stop: all on target" if n_ok >= 2 * K else f"stop: budget of {budget} iterations spent"
            self.finish_log.append(entry)
            return
        ks = sorted({k for k, _ in self.best["off"]})
        self._weight_primitives(ks)
        moved = self._move_pbs_apart(ks) if c.gru_finish_pb_gap > 0 else []
        self.extra_iters += chunk
        entry.update(action=f"extend by {chunk} iterations", weighted=[self.names[k] for k in ks], moved_pbs=moved)
        self.finish_log.append(entry)

    def _weight_primitives(self, ks: list[int]) -> None:
        """Loss weight gru_finish_weight on the primitives ks, 1 on the others (the weights of before × that)."""
        w = torch.ones(self.X.shape[0], dtype=self.dtype, device=self.device)
        w[ks] = self.cfg.gru_finish_weight
        self.wmask = (self.wmask0 * w[None, :, None]).contiguous()

    @torch.no_grad()
    def _move_pbs_apart(self, ks: list[int]) -> list[str]:
        """Each PB of ks closer than gru_finish_pb_gap to another primitive's (two primitives on one
        corner of [0, 1]^P both freeze) starts again at the best free PB point (_place_at_free_pb),
        once per primitive and training."""
        c, moved = self.cfg, []
        for k in ks:
            if self.names[k] in self._reseeded:
                continue
            pb = self.model.pb_output(self.u[:, 0])  # (K,P)
            d = torch.linalg.norm(pb - pb[k], dim=1)
            d[k] = math.inf
            j = int(torch.argmin(d))
            if float(d[j]) >= c.gru_finish_pb_gap:
                continue
            self._place_at_free_pb([k], [i for i in range(len(pb)) if i != k])
            self._reseeded.add(self.names[k])
            moved.append(f"{self.names[k]} ({float(d[j]):.3f} from {self.names[j]}) to "
                         f"{[round(v, 2) for v in self.model.pb_output(self.u[k, 0]).tolist()]}")
        return moved

    def closed_loop_score(self) -> tuple[int, float]:
        """(primitive × r on target, worst margin): `_closed_loop_eval` without the off-target list."""
        return self._closed_loop_eval()[:2]

    @torch.no_grad()
    def _closed_loop_eval(self) -> tuple[int, float, list[tuple[int, float]]]:
        """(primitive × r on target, worst margin) of the rollouts at r = 0 and r = 0.3 (eq. (7))
        of every take from its first frame, by the fidelity report's measures in scaled units (range 1):
        the margin is min over primitives and moving joints of var kept / 0.8, 1.25 / var kept
        and phase / 0.9 (>= 1 on target). Why: at r = 0 the training error can be low while a
        fast oscillation has stopped, and which iteration keeps every primitive moving varies
        (docs/rnnpb.md). Also returns the off-target (primitive index, r) pairs."""
        m = self.model
        W4x, W4h, bias, Wo, bo, h0 = gru.effective(m, m.pb_output(self.u.reshape(self.u.shape[0], -1)))
        N = self.X.shape[2]
        lo, hi, names = np.zeros(N), np.ones(N), [str(j) for j in range(N)]
        n_ok, margin, off = 0, math.inf, []
        for r in (0.0, 0.3):
            Y = gru.forward(W4x, W4h, bias, Wo, bo, h0, self.X, r, ws=self.ws_score)[4]  # (S,K,N)
            for k, n in enumerate(self.lengths.tolist()):
                x = self.X[k, :n].cpu().numpy()
                g = np.concatenate([x[:1], Y[: n - 1, k].cpu().numpy()])
                f = fidelity(g, x, names, lo, hi)
                n_ok += f.ok
                if not f.ok:
                    off.append((k, r))
                for j in f.joints:
                    v = max(j.var_kept, 1e-9)
                    margin = min(margin, v / VAR_BAND[0], VAR_BAND[1] / v, j.phase / PHASE_MIN)
        return n_ok, float(margin), off

    def use_best(self) -> None:
        """Load the weights the closed-loop selection kept (no-op without it)."""
        if self.best is not None and self.best["iteration"] != self.iteration:
            with torch.no_grad():
                self.model.load_state_dict(self.best["model"])
                self.u.copy_(self.best["u"])

    def run(self, max_iters: int | None = None, target_rmse: float | None = None,
            callback: Callable[[int, float], bool | None] | None = None) -> tuple[int, float]:
        """Train until max_iters (default cfg.max_iters), rmse <= target, or callback returns True."""
        max_iters = self.cfg.max_iters if max_iters is None else max_iters
        target = self.cfg.target_rmse if target_rmse is None else target_rmse
        it, rmse = self.iteration, float("nan")
        # the whole schedule (max_iters) includes what the finishing check grants at its end
        while self.iteration < max_iters + (self.extra_iters if max_iters == self.cfg.max_iters else 0):
            it, rmse = self.step()
            if (callback is not None and callback(it, rmse)) or rmse <= target:
                break
        return it, rmse

    # -- results --------------------------------------------------------------
    def pb_vectors(self) -> torch.Tensor:
        """(K,P) one PB per primitive: the PB output averaged over its real steps."""
        pbo = self.model.pb_output(self.u.detach()).expand(-1, self.mask.shape[1], -1)
        return (pbo * self.mask[..., None]).sum(1) / self.mask.sum(1, keepdim=True)

    def sequences(self) -> list[np.ndarray]:
        return [self.X[k, : int(n)].cpu().numpy() for k, n in enumerate(self.lengths)]

    def export(self, scaling=None, calibrate: bool = True):
        """The trained model as a TrainedRNNPB (what a service stores and serves)."""
        from palro_svc.rnnpb.store_format import TrainedRNNPB

        self.use_best()
        tm = TrainedRNNPB(cfg=self.cfg, model=self.model, names=list(self.names), pb=self.pb_vectors().detach().cpu(),
                          start_poses=self.X[:, 0].detach().cpu(), scaling=scaling, curve=list(self.curve),
                          takes=[torch.from_numpy(x) for x in self.sequences()])
        if calibrate:  # the caller may skip it: it runs recognition on every take
            tm.calibration = recognize.calibrate(tm, self.sequences())
        return tm

    # -- checkpoint / exact resume --------------------------------------------
    def state_dict(self) -> dict:
        return {
            "config": dataclasses.asdict(self.cfg), "iteration": self.iteration, "names": list(self.names),
            "model": {n: t.detach().cpu().clone() for n, t in self.model.state_dict().items()},
            "u": self.u.detach().cpu().clone(), "du": self.du.cpu().clone(),
            # deepcopy: Adam updates its moment tensors in place, a live reference would drift
            "opt": copy.deepcopy(self.opt.state_dict()) if self.opt is not None else None,
            "rng": self.gen.get_state(), "curve": [list(x) for x in self.curve],
            "finish": {"extra_iters": self.extra_iters, "log": copy.deepcopy(self.finish_log),
                       "reseeded": sorted(self._reseeded),
                       "weighted": [self.names.index(n) for n in (self.finish_log[-1].get("weighted", [])
                                                                  if self.finish_log else [])]},
            "score_log": [list(x) for x in self.score_log],
            "best": None if self.best is None else {
                "score": list(self.best["score"]), "iteration": self.best["iteration"],
                "off": [list(x) for x in self.best.get("off", [])],
                "model": {n: t.cpu().clone() for n, t in self.best["model"].items()}, "u": self.best["u"].cpu().clone()},
        }

    def load_state_dict(self, sd: dict) -> None:
        if stored_config(sd["config"]) != self.cfg:
            raise RNNPBError("checkpoint was made with a different config")
        if list(sd["u"].shape) != list(self.u.shape):
            raise RNNPBError("checkpoint was made with different data (PB shape differs)")
        self.model.load_state_dict({k: v.to(self.device) for k, v in sd["model"].items()})
        if self.gru:  # u is one of the optimiser's parameters: load in place
            with torch.no_grad():
                self.u.copy_(sd["u"])
        else:
            self.u = sd["u"].to(self.device).clone()
        self.du = sd["du"].to(self.device).clone()
        if self.opt is not None:
            self.opt.load_state_dict(sd["opt"])
        self.gen.set_state(sd["rng"])
        self.iteration = int(sd["iteration"])
        b = sd.get("best")
        self.best = None if b is None else {
            "score": (int(b["score"][0]), float(b["score"][1])), "iteration": int(b["iteration"]),
            "off": [(int(k), float(r)) for k, r in b.get("off", [])],
            "model": {n: t.to(self.device) for n, t in b["model"].items()}, "u": b["u"].to(self.device)}
        self.curve = [(int(i), float(r)) for i, r in sd["curve"]]
        fin = sd.get("finish") or {}  # a checkpoint of before the finishing check has none
        self.extra_iters, self.finish_log = int(fin.get("extra_iters", 0)), list(fin.get("log", []))
        self._reseeded = set(fin.get("reseeded", []))
        self.score_log = [(int(i), int(n), float(m)) for i, n, m in sd.get("score_log", [])]
        if self.gru:
            self._weight_primitives(list(fin.get("weighted", [])))
        self.names = list(sd["names"])


def extend(base, sequences, names, max_iters: int | None = None, cfg: RNNPBConfig | None = None,
           new_pb: str = "free", **overrides) -> Trainer:
    """A Trainer that teaches the trained GRU model `base` new primitives (docs/rnnpb.md,
    "Adding primitives"): the new takes (scaled, one per primitive) are trained together with the
    model's own takes (which it carries), starting from its weights and PBs, for
    `incremental_iters` (INCREMENTAL_ITERS per new take)
    (`sized_for`), unless max_iters is given. The closed-loop selection scores every primitive, old
    and new, so the stored weights are the latest snapshot with the most of all of them on target.
    cfg: the whole config instead (a resumed job's)."""
    if base.takes is None:
        raise RNNPBError("the model does not carry its takes (it was trained before models stored them): "
                         "train it again from its takes")
    names = list(names)
    if len(names) != len(sequences) or not names:
        raise RNNPBError("give one name per new take, and at least one take")
    clash = sorted(set(names) & set(base.names))
    if clash or len(set(names)) != len(names):
        raise RNNPBError(f"the model already has a primitive named {', '.join(clash) or 'twice'}: name the new take otherwise")
    old = [t.to(torch.float64).numpy() for t in base.takes]
    K = len(old) + len(names)
    if cfg is None:
        iters = max_iters or incremental_iters(K, len(names))
        cfg = make_config(dataclasses.asdict(base.cfg), **{"max_iters": iters, **overrides})
    return Trainer(cfg, old + list(sequences), list(base.names) + names, base=base, new_pb=new_pb)
