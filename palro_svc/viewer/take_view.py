"""`palro takes view NAME`: a recorded take on a timeline a person scrubs.

The take is logged whole, as columns (one call per joint, not per sample),
on the `take_time` timeline: the robot posed from it and its moving joints as
time series. Given a model, the network's closed-loop rollout of the
primitive trained on that take (eq. (7) at r, from the take's first frame;
the CLI computes it with `jobs.evaluation.reproduce`) is the ghost beside
it, with the fidelity numbers (variance kept, phase, RMSE) in a panel.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from palro_svc.errors import BadRequest, NotFound
from palro_svc.viewer import scene as sc

log = logging.getLogger("palro.viewer")

MOVING_STD = 1e-3  # rad: a joint that varies less is not plotted


@dataclass
class TakeView:
    take: str
    samples: int
    duration_s: float
    model_id: str = ""
    primitive: str = ""
    fidelity_line: str = ""


def _pose_columns(rec, scene: sc.RobotScene, which: str, times_s: np.ndarray, positions: np.ndarray,
                  names: list[str]) -> None:
    import rerun as rr

    for j, name in enumerate(names):
        item = scene.joints.get((which, name))
        if item is None:
            continue
        joint, lo, hi = item
        values = np.clip(positions[:, j], lo, hi) if hi > lo else positions[:, j]
        rec.send_columns(f"tf/{which}/{name}", indexes=[rr.TimeColumn("take_time", duration=times_s)],
                         columns=joint.compute_transform_columns(values, clamp=False))


def _series_columns(rec, times_s: np.ndarray, positions: np.ndarray, names: list[str], kind: str,
                    only: np.ndarray) -> None:
    import rerun as rr

    color = sc.STATE_COLOR if kind == "state" else sc.TARGET_COLOR
    for j in np.flatnonzero(only):
        path = f"joints/{names[j]}/{kind}"
        sc.style_line(rec, path, color, f"{names[j]} {'take' if kind == 'state' else 'rollout'}",
                      2.0 if kind == "state" else 1.5)
        rec.send_columns(path, indexes=[rr.TimeColumn("take_time", duration=times_s)],
                         columns=rr.Scalars.columns(scalars=positions[:, j]))


def log_take(rec, robot_urdf: str, take, ghost: bool = False) -> tuple[TakeView, sc.RobotScene]:
    """Log `take` (recorder.client.Take) whole; `ghost`: room for a rollout."""
    names = list(take.joint_names)
    if len(take.stamps_ns) < 2:
        raise BadRequest(f"take {take.name!r} has {len(take.stamps_ns)} sample(s): nothing to scrub")
    times = take.times
    scene = sc.RobotScene(rec, robot_urdf, names, ghost=ghost)
    rec.send_blueprint(sc.take_blueprint(take.name, rollout=ghost, urdf_name=scene.urdf_name))
    _pose_columns(rec, scene, "robot", times, take.positions, names)
    _series_columns(rec, times, take.positions, names, "state", take.positions.std(0) > MOVING_STD)
    return TakeView(take.name, len(times), float(times[-1])), scene


def primitive_of(model, take_name: str):
    """The primitive of a LoadedModel trained on take `take_name`."""
    prim = next((p for p in model.info.primitives if p.take == take_name), None)
    if prim is None:
        raise NotFound(f"model {model.model_id} has no primitive trained on take {take_name!r}; its takes: "
                       + ", ".join(p.take for p in model.info.primitives))
    return prim


def log_rollout(rec, scene: sc.RobotScene, take, view: TakeView, generated: np.ndarray, model_joints: list[str],
                step_s: float, model_id: str, primitive: str, r: float, fidelity=None) -> TakeView:
    """The network's rollout, (T, J) rad over `model_joints` at `step_s`, as
    the ghost and as blue time series; `fidelity` (rnnpb.fidelity.Fidelity) in a panel."""
    names = list(take.joint_names)
    missing = [n for n in model_joints if n not in names]
    if missing:
        raise BadRequest(f"take {take.name!r} has no joint(s) {', '.join(missing)} the model drives")
    steps = len(generated)
    t_net = np.arange(steps) * step_s
    # Joints the model does not drive hold the take's first frame.
    full = np.repeat(take.positions[:1], steps, axis=0)
    cols = [names.index(n) for n in model_joints]
    full[:, cols] = generated
    _pose_columns(rec, scene, "target", t_net, full, names)
    drive = np.zeros(len(names), bool)
    drive[cols] = (take.positions.std(0) > MOVING_STD)[cols]
    _series_columns(rec, t_net, full, names, "target", drive)
    lines = [f"**model** {model_id}, primitive **{primitive}**, r = {r:g}, {steps} steps of {step_s:g} s"]
    if fidelity is not None:
        lines += [f"**{fidelity.line()}**", "", "| joint | var kept | phase | shift s | RMSE rad |",
                  "|---|---|---|---|---|"]
        lines += [f"| {j.joint} | {j.var_kept:.2f} | {j.phase:.2f} | {j.shift_s:+.1f} | {j.rmse_rad:.3f} |"
                  for j in fidelity.joints]
    sc.set_seconds(rec, 0.0)
    sc.text(rec, "status/fidelity", "\n".join(lines))
    view.model_id, view.primitive = model_id, primitive
    view.fidelity_line = fidelity.line() if fidelity is not None else ""
    return view
