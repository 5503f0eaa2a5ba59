"""Exact pruning (branch and bound) of recognition's candidates (issue 28, docs/rnnpb.md).

Recognition scores M = K × V candidates (a learned PB on the window replayed at one speed) by
their mean one-step squared error over their valid steps. Scoring all of them to the end is
most of a window's cost, and most are far from the best: this runs them in chunks of steps and
drops a candidate as soon as it provably cannot matter. What is computed for the others is
what the full pass computes, to the bit with MKL (measured; see MIN_ROWS), to 1e-6 elsewhere.

Why it is exact: errors are ≥ 0, so the SSE of candidate j over the steps run so far, divided
by the number of its valid steps in all, n_j (replays of different speeds have different
lengths; burn-in steps are not scored), is a lower bound LB_j of its final mse, and LB_j only
grows. After the first chunk the few most promising candidates (lowest mean error so far) are
run to the end: their best mse is an upper bound U of the best candidate's. A candidate is
dropped when LB_j > U + margin, or when LB_j is above the exact mse of another speed of the
same primitive (then it cannot be that primitive's best speed either). The best candidate is
never dropped (its LB ≤ its mse ≤ U); a dropped one's mse is > best + margin, which the caller
chooses so that its share of recognition's confidence is negligible (recognize.PRUNE_MARGIN_T).

Chunk sizes and the number of leaders were chosen by CPU time on the DEV models (K = 8 and 32;
docs/rnnpb.md): the step loop is bound by per-op overhead once few candidates are left, so
checks are a few steps apart, not every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from palro_svc.rnnpb import gru

FIRST = 12  # steps every candidate runs before the leaders are chosen
CHUNK = 8  # steps between two bound checks afterwards
LEADERS = 4  # candidates run to the end first, for the upper bound U
# Fewer rows than this take another gemm kernel in MKL (1-3 rows: a last-bit difference, measured);
# a smaller batch is padded with copies, so every candidate's numbers are the full pass's bits.
MIN_ROWS = 4


@dataclass
class Pruned:
    value: np.ndarray  # (M,) mean SSE per valid step; where not `exact`, the lower bound it was dropped at
    exact: np.ndarray  # (M,) bool: run to the end
    steps: int  # candidate-steps run (padding rows not counted)
    full_steps: int  # candidate-steps of one pass over all (M × S)


@torch.no_grad()
def pruned_mse(W4x, W4h, bias, Wo, bo, h0, X, last, burn: int, group, margin: float,
               first: int = FIRST, chunk: int = CHUNK, leaders: int = LEADERS) -> Pruned:
    """Teacher-forced one-step errors (eq. (7), r = 1) of M candidates, pruned exactly.

    W4x..h0 as gru.effective returns them for the M candidates (bias (M,4H)); X (M,T,N) the
    teacher of each; last (M,) its number of steps (step t predicts frame t+1; steps burn ≤ t <
    last[j] are scored, the rest is padding); group (M,) which primitive each is (a candidate
    above the exact mse of its group's best speed so far is dropped); margin ≥ 0 in mse units
    (0: only the argmin is guaranteed; inf: nothing is dropped for U)."""
    M, T, _ = X.shape
    S, H = T - 1, h0.shape[-1]
    last = np.minimum(np.asarray(last), S)
    group = np.asarray(group)
    t = torch.arange(S)[:, None]
    mask = ((t >= burn) & (t < torch.as_tensor(last)[None])).to(X.dtype)  # (S,M) the full pass's valid steps
    n_valid = mask.sum(0).clamp(min=1)  # (M,) as the full pass divides
    E = torch.zeros(S, M, dtype=X.dtype)  # per-step squared errors summed over joints, 0 where not run
    exact, alive = np.zeros(M, bool), np.ones(M, bool)
    state = h0.expand(M, H).clone()  # (M,H) each candidate's hidden state at the chunk boundary
    steps = 0

    def run(idx: np.ndarray, a: int, b: int) -> None:
        """Steps a..b-1 of the candidates idx from their states: their errors stored, states moved on."""
        nonlocal steps
        m = len(idx)
        i = torch.as_tensor(np.concatenate([idx, np.repeat(idx[:1], MIN_ROWS - m)]) if m < MIN_ROWS else idx)
        Xi = X[i, a: b + 1]  # (m', b-a+1, N)
        Hs, Y = gru.forward(W4x, W4h, bias[i], Wo, bo, state[i], Xi, 1.0)[3:]
        e = Y - Xi.transpose(0, 1)[1:]  # (b-a, m', N)
        i = i[:m]
        E[a:b, i] = (e * e).sum(2)[:, :m] * mask[a:b, i]
        state[i] = Hs[-1, :m]
        steps += m * (b - a)

    def mse() -> np.ndarray:
        """(M,) E summed and divided as the full pass does it (the same shapes, so the same bits for
        a candidate run to the end); for the others a lower bound, float rounding being monotone."""
        return (E.sum(0) / n_valid).double().numpy()

    def finish(idx: np.ndarray) -> None:
        exact[idx], alive[idx] = True, False

    c1 = min(first, S)
    run(np.arange(M), 0, c1)
    finish(np.nonzero(last <= c1)[0])
    if alive.any():  # the leaders: lowest mean error so far, run to the end
        so_far = E[:c1].sum(0).numpy() / np.maximum(np.minimum(last, c1) - burn, 1)
        open_ = np.nonzero(alive)[0]
        lead = open_[np.argsort(so_far[open_], kind="stable")[:leaders]]
        run(lead, c1, int(last[lead].max()))
        finish(lead)
    a = c1
    while True:
        value = mse()
        best_of_group = np.full(group.max() + 1, np.inf)
        np.minimum.at(best_of_group, group[exact], value[exact])
        alive &= ~(value > np.minimum(value[exact].min() + margin, best_of_group[group]))
        idx = np.nonzero(alive)[0]
        if not len(idx):
            return Pruned(value=value, exact=exact.copy(), steps=steps, full_steps=M * S)
        b = min(a + chunk, int(last[idx].max()))
        run(idx, a, b)
        finish(idx[last[idx] <= b])
        a = b
