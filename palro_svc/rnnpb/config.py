"""RNNPB configuration: the paper's symbols as named fields, plus our own.

Fields marked "Table 1/3" come from Kuremoto et al. (PALRO RNNPB + Q-learning);
everything else is a choice the paper leaves open (see docs/rnnpb.md for why).
`config_from_preset("exp1", optimizer="paper")` builds a config and refuses
unknown keys or wrong types, so a typo in a service's config is an error, not a
silently ignored override.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, fields

from palro_svc.rnnpb.errors import RNNPBError


# Upper bounds on the network's sizes and the training length (the paper's
# networks are 20-30 units; these leave room for any real robot).
MAX_SIZES = {"n_in": 1024, "n_hidden": 4096, "n_pb": 64, "n_context": 4096, "gru_hidden": 4096}
MAX_ITERS = 1_000_000


@dataclass(frozen=True)
class RNNPBConfig:
    # --- network size (Table 1/3) ------------------------------------------
    n_in: int = 20  # N: input nodes = output nodes = joints modelled
    n_hidden: int = 30  # H: hidden nodes, eq.(2)
    n_pb: int = 2  # P: parametric-bias nodes
    n_context: int = 30  # M: context nodes, eq.(4)
    # --- eq.(1) sigmoid gradients (Table 1/3) --------------------------------
    alpha: float = 2.0  # α: f(z) = 1/(1+exp(-αz)) for hidden and context nodes
    alpha_pb: float = 5.0  # α_pb: same sigmoid for the PB nodes
    # --- weights: BPTT learning rate (Table 1/3) -----------------------------
    beta: float = 0.02  # β: plain gradient-descent rate on the weights ("paper" mode)
    # --- eq.(5) PB update (Table 1/3) ----------------------------------------
    eta1: float = 0.9  # η1: learning coefficient of the PB nodes
    eta2: float = 0.9  # η2: momentum ("learning rate of PB nodes" in the paper)
    l: int = 20  # l: width of the time window the PB delta is summed over
    k1: float = 0.9  # k1: weight of the windowed back-propagated delta
    k2: float = 0.9  # k2: weight of the smoothness (discrete Laplacian) term

    # --- the cell (docs/rnnpb.md) --------------------------------------------
    # "gru" (default): a GRU with the PB as an input, trained free-running (rnnpb/gru.py);
    # "elman": the paper's eqs. (2)-(4), trained by the fields below (paper_faithful() = Table 1/3).
    cell: str = "gru"
    gru_hidden: int = 64  # hidden units of the GRU (n_hidden / n_context size the Elman network)
    gru_lr: float = 3e-3  # Adam step on the GRU weights
    gru_lr_final: float = 3e-4  # cosine decay to this: lets a rollout that collapsed at the end of the ramp recover
    pb_lr: float = 0.01  # Adam step on the PB internal values u (gru cell)
    gru_ramp_frac: float = 0.3  # teacher ratio r of eq. (7) goes 1 -> gru_r_floor over this fraction of max_iters
    gru_noise: float = 0.02  # std of Gaussian noise on the input (scaled units)
    gru_loss_floor: float = 0.02  # loss weight 1/(std + floor)² per primitive and joint
    gru_var_loss: float = 0.0  # weight of the rollout-variance term: mean over moving joints of log²(var(y)/var(take))
    gru_r_floor: float = 0.4  # teacher ratio held after the ramp until gru_r_floor_end, then annealed to 0
    gru_r_floor_end: float = 0.6  # fraction of max_iters where the held floor starts to anneal (to 0 at +0.25)
    gru_select_every: int = 100  # > 0: every so many iterations after the ramp score the rollouts (r = 0, 0.3) of
    #                              each take, keep the best-scoring weights (closed-loop fidelity, train.closed_loop_score)
    # finishing check (issue 28, docs/rnnpb.md "Off the suite"): at max_iters, while a primitive × r is
    # off target in the selected snapshot, go on in chunks, the off-target primitives' loss weighted up
    gru_finish_iters: float = 0.5  # budget of the extension, a fraction of max_iters (0 = off: stop at max_iters)
    gru_finish_chunk: float = 0.1  # one extension chunk, a fraction of max_iters; the check runs at its end
    gru_finish_weight: float = 4.0  # loss weight of an off-target primitive during a chunk (others 1)
    gru_finish_lr: float = 1e-3  # the Adam step restarts at this in each chunk, cosine to gru_lr_final (0: stay)
    gru_finish_r: float = 0.4  # teacher ratio at a chunk's start, annealed to 0 over its first half
    gru_finish_pb_gap: float = 0.1  # an off-target PB closer than this to another starts again at a free point
    # --- our choices (the paper is silent) -----------------------------------
    bias: bool = True  # biases on hidden, output and context nodes
    learn_c0: bool = True  # initial context is one learned vector shared by all primitives
    pb_momentum: str = "iteration"  # eq.(5) η2·Δu^{t-1}: over learning "iteration"s (Tani) or "time" steps
    pb_time_varying: bool = False  # True: u per time step (paper); False: one u per primitive, as generation uses
    pb_step_clip: float = 0.02  # max norm of eq.(5)'s η1[...] term per (primitive, t); 0 = off (paper)
    pb_init_std: float = 0.1  # std of the initial PB internal values (breaks symmetry)
    optimizer: str = "adam"  # "paper": SGD(β) on weights; "adam": Adam + gradient clipping
    adam_lr: float = 0.01  # Adam step size on the weights
    adam_lr_final: float = 0.001  # cosine decay of the Adam step to this value over max_iters
    grad_clip: float = 1.0  # max global norm of the weight gradient (adam mode)
    # closed-loop training (eq.(7) applied during training, see docs/rnnpb.md):
    closed_loop: str = "scheduled"  # "none" (teacher forcing, paper) | "scheduled"
    # scheduled r (piecewise linear in the iteration, fractions of max_iters):
    #   r_train_start -> r_train_hold over [0, cl_ramp_frac], held until cl_anneal_start,
    #   -> r_train_end over [cl_anneal_start, cl_anneal_end], then r_train_end to the end.
    r_train_start: float = 1.0  # teacher ratio r at iteration 0
    # default: straight to closed loop over the first 15 %; a plateau r_train_hold > 0 (tried: 0.2,
    # annealed 0.4 -> 0.85) fits r = 0.3 far better but loses it again in the anneal (docs/rnnpb.md)
    r_train_hold: float = 0.0  # partly teacher-forced plateau (0 = none)
    r_train_end: float = 0.0  # closed loop, as generation at r = 0
    cl_ramp_frac: float = 0.15
    cl_anneal_start: float = 0.15
    cl_anneal_end: float = 0.15
    # anti-collapse term in closed-loop iterations (r = 0): λ Σ_k Σ_j w (var_t y − var_t x_d)², see bptt
    var_loss: float = 0.0  # λ of the anti-collapse variance term; 0 = off (default: see docs/rnnpb.md)
    var_loss_norm: bool = True  # w = 1/(var_t x_d + 1e-4)²: relative mismatch instead of absolute
    input_noise: float = 0.01  # std of Gaussian noise added to the input after eq.(7) (scaled units)
    io_norm: str = "none"  # "none" (paper) | "data": fixed per-joint mean/std normalisation of input and output
    io_norm_floor: float = 0.02  # smallest std used by io_norm (scaled units): still joints are not blown up
    max_iters: int = 4000  # training length (also sets the r / lr schedules)
    target_rmse: float = 0.0  # Trainer.run stops when rmse <= target (0 = never early)
    init_scale: float = 1.0  # weights ~ U(±init_scale/sqrt(fan_in))
    dtype: str = "float64"  # tiny matrices: float64 costs nothing on CPU and keeps BPTT exact
    num_threads: int = 1  # torch threads for this process (1 is fastest at this size); 0 = leave
    seed: int = 0
    # recognition (Tani's mirror system: PB inferred with frozen weights):
    rec_iters: int = 20  # gradient steps on the PB
    rec_lr: float = 0.3  # Adam step on the PB internal value u
    rec_starts: int = 0  # extra random starting points besides the K learned PBs
    rec_burn_in: int = 3  # first steps left out of the error (the context is not yet settled)
    rec_margin: float = 1.5  # thresholds = margin × worst calibration value

    def __post_init__(self) -> None:
        checks = [
            (self.n_in > 0 and self.n_hidden > 0 and self.n_pb > 0 and self.n_context > 0, "sizes must be > 0"),
            (self.alpha > 0 and self.alpha_pb > 0, "alpha and alpha_pb must be > 0"),
            (self.l >= 0, "l must be >= 0"),
            (self.pb_momentum in ("iteration", "time"), "pb_momentum must be 'iteration' or 'time'"),
            (self.optimizer in ("paper", "adam"), "optimizer must be 'paper' or 'adam'"),
            (self.cell in ("gru", "elman"), "cell must be 'gru' or 'elman'"),
            (self.cell == "elman" or self.optimizer == "adam", "optimizer 'paper' trains the Elman cell only (cell='elman')"),
            (self.gru_hidden > 0 and self.gru_lr > 0 and self.gru_lr_final > 0 and self.pb_lr > 0,
             "gru_hidden, gru_lr, gru_lr_final and pb_lr must be > 0"),
            (0.0 <= self.gru_ramp_frac <= 1.0, "gru_ramp_frac must be in [0, 1]"),
            (self.gru_noise >= 0 and self.gru_loss_floor > 0, "gru_noise must be >= 0 and gru_loss_floor > 0"),
            (self.gru_var_loss >= 0 and 0.0 <= self.gru_r_floor < 1.0 and 0.0 <= self.gru_r_floor_end <= 1.0,
             "gru_var_loss must be >= 0, gru_r_floor in [0, 1), gru_r_floor_end in [0, 1]"),
            (self.gru_select_every >= 0, "gru_select_every must be >= 0"),
            (self.gru_finish_iters >= 0 and 0 < self.gru_finish_chunk <= 1 and self.gru_finish_weight >= 1
             and self.gru_finish_lr >= 0 and self.gru_finish_pb_gap >= 0 and 0 <= self.gru_finish_r < 1,
             "gru_finish_iters >= 0, gru_finish_chunk in (0, 1], gru_finish_weight >= 1, gru_finish_lr and "
             "gru_finish_pb_gap >= 0, gru_finish_r in [0, 1)"),
            (self.closed_loop in ("none", "scheduled"), "closed_loop must be 'none' or 'scheduled'"),
            (all(0.0 <= v <= 1.0 for v in (self.r_train_start, self.r_train_hold, self.r_train_end)),
             "teacher ratios must be in [0, 1]"),
            (0.0 <= self.cl_ramp_frac <= self.cl_anneal_start <= self.cl_anneal_end <= 1.0,
             "need 0 <= cl_ramp_frac <= cl_anneal_start <= cl_anneal_end <= 1"),
            (self.io_norm in ("none", "data"), "io_norm must be 'none' or 'data'"),
            (self.io_norm_floor > 0, "io_norm_floor must be > 0"),
            (self.dtype in ("float32", "float64"), "dtype must be 'float32' or 'float64'"),
            (0 < self.max_iters <= MAX_ITERS, f"max_iters must be within 1..{MAX_ITERS}, not {self.max_iters}"),
            (self.var_loss >= 0, "var_loss must be >= 0"),
        ]
        for ok, msg in checks:
            if not ok:
                raise RNNPBError(f"RNNPBConfig: {msg}")
        # Bounds, so that a typo (n_hidden=1000000000) is refused in one line
        # instead of failing the job out of memory.
        for name, cap in MAX_SIZES.items():
            if getattr(self, name) > cap:
                raise RNNPBError(f"RNNPBConfig: {name}={getattr(self, name)} is over its bound {cap}")


# PB nodes of the GRU cell (the Elman cell keeps Table 1/3's P = 2). With α_pb = 5 the learned
# PBs go to corners of [0, 1]^P: P = 2 has 4 corners, and 6 primitives put two on one PB
# (measured: smallest PB gap 0.003, both primitives frozen); P = 4 has 16 (docs/rnnpb.md).
GRU_N_PB = 4

# Sizes from the number of primitives K (docs/rnnpb.md, "Sizes from K"; tuned on the motion
# suite's DEV draw, reported on TEST): up to SIZE_BASE_K primitives the sizes of before; beyond,
# hidden units grow with sqrt(K) (DEV K = 16: 96 units and 6000 iterations put 32/32 on target,
# 64 units and 7000 iterations 30/32, 64 and 4000 16/32), iterations grow linearly, and the PB
# nodes keep at least one corner of [0, 1]^P per primitive for the saturated PBs to settle in.
SIZE_BASE_K = 6
SIZE_BASE = dict(gru_hidden=64, n_pb=GRU_N_PB, max_iters=4000)
ITERS_PER_EXTRA_PRIMITIVE = 200
# Adding primitives to a trained model (train.extend): INCREMENTAL_ITERS iterations per new take, all the
# old takes rehearsed in every one, from the model's weights and a free PB start (issue 28, docs/rnnpb.md
# "Adding primitives": DEV K = 8 + 1 on target from 250 on; a bow taught to a sweep and a shrug 5/6 at
# 400, 6/6 at 600 and 800). Before: 0.3 of a full training (INCREMENTAL_FRACTION; 1380 iterations at
# K = 9), the bench's side-by-side baseline.
INCREMENTAL_ITERS = 600
INCREMENTAL_FRACTION = 0.3


def incremental_iters(K: int, k_new: int) -> int:
    """Iterations of teaching a trained model k_new more primitives (K in all), never more than a
    full training of the K (`sized_for`)."""
    return max(1, min(INCREMENTAL_ITERS * k_new, sized_for(K)["max_iters"]))


# Fast takes (issue 28, docs/rnnpb.md "Sizes from K"): a take is fast when one of its moving joints
# oscillates at FAST_HZ or more (<= 6.7 network steps a period); each counts FAST_WEIGHT more primitives
# in the hidden-unit rule. OOS-DEV K = 12 with 6 fast: 80 units 15/24 on target (a 2.4 Hz nod frozen at
# 0.00), 128 units 22/24 at the schedule's end, 24/24 after the finishing check. The suite's generated
# draws have none (sizes unchanged for them).
FAST_HZ = 1.5
FAST_WEIGHT = 2


def fast_takes(takes, step_s: float = 0.1) -> int:
    """How many takes ((T, N) scaled, range 1 per joint) have a moving joint (std > 1 % of the range)
    whose dominant frequency is FAST_HZ or more, periodic (>= 2 cycles, the peak >= half the power)."""
    import numpy as np  # here: importing the config must not import numpy (cli startup)

    from palro_svc.rnnpb.fidelity import MOVING_FRAC, dominant_frequency

    n = 0
    for x in takes:
        x = np.asarray(x, float)
        for j in np.flatnonzero(x.std(0) > MOVING_FRAC):
            f, share = dominant_frequency(x[:, j], step_s)
            if f >= FAST_HZ and share >= 0.5 and f * len(x) * step_s >= 2.0:
                n += 1
                break
    return n


def sized_for(K: int, n_fast: int = 0) -> dict:
    """{"gru_hidden", "n_pb", "max_iters"} for a GRU model of K primitives, n_fast of them fast
    (`fast_takes`; the sizing rule). The hidden units grow with sqrt(K + FAST_WEIGHT·n_fast)."""
    if K < 1:
        raise RNNPBError(f"need at least one primitive, not {K}")
    k_h = K + FAST_WEIGHT * max(0, n_fast)
    H = SIZE_BASE["gru_hidden"] * math.sqrt(max(k_h, SIZE_BASE_K) / SIZE_BASE_K)
    if K <= SIZE_BASE_K:
        return {**SIZE_BASE, "gru_hidden": max(SIZE_BASE["gru_hidden"], 16 * int(H // 16))}
    return {"gru_hidden": max(SIZE_BASE["gru_hidden"], 16 * int(H // 16)),  # multiples of 16, rounded down
            "n_pb": max(SIZE_BASE["n_pb"], math.ceil(math.log2(K))),
            "max_iters": SIZE_BASE["max_iters"] + ITERS_PER_EXTRA_PRIMITIVE * (K - SIZE_BASE_K)}


# Table 1 (Experiment I, 20 joints) and Table 3 (Experiment II, 8 joints).
PRESETS: dict[str, dict] = {
    "exp1": dict(n_in=20, n_hidden=30, n_pb=2, n_context=30, beta=0.02, eta1=0.9, eta2=0.9,
                 l=20, k1=0.9, k2=0.9, alpha=2.0, alpha_pb=5.0),
    "exp2": dict(n_in=8, n_hidden=20, n_pb=2, n_context=30, beta=0.01, eta1=0.1, eta2=0.9,
                 l=20, k1=0.8, k2=0.5, alpha=2.0, alpha_pb=5.0),
}

# What "paper-faithful" means for the fields the paper leaves open: plain
# gradient descent, teacher forcing, no noise, a PB per time step, eq.(5) unclipped.
PAPER_FAITHFUL = dict(cell="elman", n_pb=2, optimizer="paper", closed_loop="none", input_noise=0.0, pb_step_clip=0.0,
                      pb_time_varying=True,
                      io_norm="none", var_loss=0.0)


# Opt-in closed-loop recipe (docs/rnnpb.md): fixed per-joint normalisation, then a partly
# teacher-forced plateau r = 0.2 annealed to closed loop. Fixes the r = 0 collapse on a small
# oscillating case (tests/test_rnnpb_behaviour.py) but, at 5000 iterations, not yet on Exp I's four.
CLOSED_LOOP_HOLD = dict(io_norm="data", r_train_hold=0.2, cl_ramp_frac=0.05, cl_anneal_start=0.4, cl_anneal_end=0.85,
                        input_noise=0.0)


def _check_type(name: str, value, typ) -> object:
    # dataclass annotations are strings under `from __future__ import annotations`
    typ = {"int": int, "float": float, "bool": bool, "str": str}[typ] if isinstance(typ, str) else typ
    if typ is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)  # 1 for 1.0 is fine
    if typ is int and isinstance(value, bool) or not isinstance(value, typ):
        raise RNNPBError(f"RNNPBConfig.{name} must be {typ.__name__}, got {type(value).__name__} {value!r}")
    return value


def make_config(base: dict | None = None, **overrides) -> RNNPBConfig:
    """RNNPBConfig from a dict of fields (e.g. a stored model's config) with type checks."""
    known = {f.name: f.type for f in fields(RNNPBConfig)}
    merged = dict(base or {})
    merged.update(overrides)
    unknown = sorted(set(merged) - set(known))
    if unknown:
        raise RNNPBError(f"unknown RNNPB config key(s): {', '.join(unknown)}; known: {', '.join(known)}")
    return RNNPBConfig(**{k: _check_type(k, v, known[k]) for k, v in merged.items()})


def config_from_preset(name: str, primitives: int | None = None, takes=None, **overrides) -> RNNPBConfig:
    """Preset "exp1" (Table 1) or "exp2" (Table 3) with overrides checked by name and type.
    primitives: K, for the GRU cell's sizes by `sized_for` (what is given in overrides wins);
    takes: the K scaled takes, so that the fast ones count (`fast_takes`)."""
    if name not in PRESETS:
        raise RNNPBError(f"unknown RNNPB preset {name!r}; known: {', '.join(PRESETS)}")
    if overrides.get("optimizer") == "paper":  # gradient descent with β is the paper's, on the paper's cell
        overrides.setdefault("cell", "elman")
    if overrides.get("cell", RNNPBConfig.cell) == "gru":
        n_fast = fast_takes(takes) if takes is not None else 0
        for key, value in (sized_for(primitives, n_fast) if primitives else {"n_pb": GRU_N_PB}).items():
            overrides.setdefault(key, value)
    return make_config(PRESETS[name], **overrides)


def stored_config(d: dict) -> RNNPBConfig:
    """The config of a stored model or checkpoint. Blobs written before the GRU cell existed
    have no "cell" field and are Elman networks: they load as such."""
    d = dict(d)
    d.setdefault("cell", "elman")
    return make_config(d)


def paper_faithful(cfg: RNNPBConfig, **overrides) -> RNNPBConfig:
    """Same network, trained as the paper describes (SGD β, teacher forcing)."""
    return make_config(dataclasses.asdict(cfg), **{**PAPER_FAITHFUL, **overrides})
