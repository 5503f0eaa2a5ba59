"""A trained RNNPB as bytes and back: everything a generator or recognizer needs.

The blob is torch.save of a plain dict (tensors, lists, str, float, int, bool)
so torch.load(weights_only=True) opens it: no pickled classes, nothing a
malicious blob could execute. Layout (FORMAT_VERSION 1):

  format "palro-rnnpb", version 1
  config       dict of RNNPBConfig fields (rebuilds the exact network; no "cell" = an Elman
               network written before the GRU cell existed)
  weights      {name: tensor} the cell's parameters (model.weight_names) + x_mean, x_scale (fixed joint
               normalisation; absent in older blobs = identity)
  names        [str] primitive names, K
  pb           (K,P) PB vector per primitive (PB output, mean over its steps)
  start_poses  (K,N) scaled first frame of each take (default start for generation)
  scaling      {"names": [str], "lower": [float], "upper": [float]} or None
  curve        [[iteration, rmse], ...] training curve
  calibration  {str: float} recognition thresholds (recognize.calibrate)
  takes        [(T_k,N) float32] the training takes, scaled (optional: recognition compares a
               window's motion with them, recognize.motion_mismatch; absent in older blobs)
"""

from __future__ import annotations

import dataclasses
import io
from dataclasses import dataclass, field

import torch

from palro_svc.rnnpb.config import RNNPBConfig, stored_config
from palro_svc.rnnpb.data import JointScaling
from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.rnnpb.model import NORM_NAMES, build_model

FORMAT = "palro-rnnpb"
FORMAT_VERSION = 1


@dataclass
class TrainedRNNPB:
    cfg: RNNPBConfig
    model: RNNPB
    names: list[str]
    pb: torch.Tensor  # (K,P)
    start_poses: torch.Tensor  # (K,N) scaled
    scaling: JointScaling | None = None
    curve: list = field(default_factory=list)
    calibration: dict = field(default_factory=dict)
    takes: list | None = None  # [(T_k,N) tensor] scaled training takes (recognize.motion_mismatch)

    def to_bytes(self) -> bytes:
        blob = {
            "format": FORMAT, "version": FORMAT_VERSION,
            "config": dataclasses.asdict(self.cfg),
            "weights": {n: getattr(self.model, n).detach().cpu().clone() for n in self.model.weight_names + NORM_NAMES},
            "names": list(self.names),
            "pb": self.pb.detach().cpu().clone(),
            "start_poses": self.start_poses.detach().cpu().clone(),
            "scaling": self.scaling.to_dict() if self.scaling is not None else None,
            "curve": [[int(i), float(r)] for i, r in self.curve],
            "calibration": {str(k): float(v) for k, v in self.calibration.items()},
        }
        if self.takes is not None:  # float32: the motion check needs per-joint stds, not 1e-16
            blob["takes"] = [torch.as_tensor(t).detach().cpu().to(torch.float32).clone() for t in self.takes]
        buf = io.BytesIO()
        torch.save(blob, buf)
        return buf.getvalue()

    @classmethod
    def from_bytes(cls, data: bytes, device: str | torch.device = "cpu") -> "TrainedRNNPB":
        try:
            blob = torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
        except Exception as e:  # a truncated or foreign blob: say so in one line
            raise RNNPBError(f"not a readable RNNPB model blob: {e}") from e
        if not isinstance(blob, dict) or blob.get("format") != FORMAT:
            raise RNNPBError("not an RNNPB model blob (format tag missing)")
        if blob.get("version") != FORMAT_VERSION:
            raise RNNPBError(f"RNNPB model blob version {blob.get('version')}, this code reads {FORMAT_VERSION}")
        cfg = stored_config(blob["config"])  # carries the cell: blobs from before the GRU load as Elman
        model = build_model(cfg)
        with torch.no_grad():
            for n in model.weight_names + tuple(m for m in NORM_NAMES if m in blob["weights"]):  # no norm: identity
                w = blob["weights"][n]
                if w.shape != getattr(model, n).shape:
                    raise RNNPBError(f"weight {n} has shape {tuple(w.shape)}, config wants {tuple(getattr(model, n).shape)}")
                getattr(model, n).copy_(w)
        model.to(device)
        sc = blob["scaling"]
        return cls(cfg=cfg, model=model, names=list(blob["names"]), pb=blob["pb"], start_poses=blob["start_poses"],
                   scaling=JointScaling.from_dict(sc) if sc is not None else None,
                   curve=[(int(i), float(r)) for i, r in blob["curve"]], calibration=dict(blob["calibration"]),
                   takes=_takes(blob.get("takes"), len(blob["names"]), cfg.n_in))


def _takes(takes, K: int, N: int):
    if takes is None:
        return None
    if not isinstance(takes, list) or len(takes) != K or any(
            not isinstance(t, torch.Tensor) or t.ndim != 2 or t.shape[1] != N for t in takes):
        raise RNNPBError(f"model blob: takes must be {K} tensors of shape (T, {N})")
    return takes
