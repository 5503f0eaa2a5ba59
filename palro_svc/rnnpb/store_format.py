"""A trained RNNPB as bytes and back: everything a generator or recognizer needs.

The blob is torch.save of a plain dict (tensors, lists, str, float, int, bool)
so torch.load(weights_only=True) opens it: no pickled classes, nothing a
malicious blob could execute. Layout (FORMAT_VERSION 1):

  format "palro-rnnpb", version 1
  config       dict of RNNPBConfig fields (rebuilds the exact network)
  weights      {name: tensor} RNNPB parameters + x_mean, x_scale (fixed joint
               normalisation; absent in older blobs = identity)
  names        [str] primitive names, K
  pb           (K,P) PB vector per primitive (PB output, mean over its steps)
  start_poses  (K,N) scaled first frame of each demo (default start for generation)
  scaling      {"names": [str], "lower": [float], "upper": [float]} or None
  curve        [[iteration, rmse], ...] training curve
  calibration  {str: float} recognition thresholds (recognize.calibrate)
"""

from __future__ import annotations

import dataclasses
import io
from dataclasses import dataclass, field

import torch

from palro_svc.rnnpb.config import RNNPBConfig, make_config
from palro_svc.rnnpb.data import JointScaling
from palro_svc.rnnpb.errors import RNNPBError
from palro_svc.rnnpb.model import NORM_NAMES, PARAM_NAMES, RNNPB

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

    def pb_of(self, name: str) -> torch.Tensor:
        if name not in self.names:
            raise RNNPBError(f"no primitive {name!r}; known: {', '.join(self.names)}")
        return self.pb[self.names.index(name)]

    def to_bytes(self) -> bytes:
        blob = {
            "format": FORMAT, "version": FORMAT_VERSION,
            "config": dataclasses.asdict(self.cfg),
            "weights": {n: getattr(self.model, n).detach().cpu().clone() for n in PARAM_NAMES + NORM_NAMES},
            "names": list(self.names),
            "pb": self.pb.detach().cpu().clone(),
            "start_poses": self.start_poses.detach().cpu().clone(),
            "scaling": self.scaling.to_dict() if self.scaling is not None else None,
            "curve": [[int(i), float(r)] for i, r in self.curve],
            "calibration": {str(k): float(v) for k, v in self.calibration.items()},
        }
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
        cfg = make_config(blob["config"])
        model = RNNPB(cfg)
        with torch.no_grad():
            for n in PARAM_NAMES + tuple(m for m in NORM_NAMES if m in blob["weights"]):  # no norm: identity
                w = blob["weights"][n]
                if w.shape != getattr(model, n).shape:
                    raise RNNPBError(f"weight {n} has shape {tuple(w.shape)}, config wants {tuple(getattr(model, n).shape)}")
                getattr(model, n).copy_(w)
        model.to(device)
        sc = blob["scaling"]
        return cls(cfg=cfg, model=model, names=list(blob["names"]), pb=blob["pb"], start_poses=blob["start_poses"],
                   scaling=JointScaling.from_dict(sc) if sc is not None else None,
                   curve=[(int(i), float(r)) for i, r in blob["curve"]], calibration=dict(blob["calibration"]))
