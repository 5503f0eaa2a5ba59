"""The PALRO-class humanoid every palro process agrees on: its URDF and home pose.

The joints, in the order of every JointState and JointTarget, are
`palro_svc.robot.model.JOINT_NAMES`; their limits are in `palro.urdf` beside
this file. That URDF is generated from the body table in `palro_sim.humanoid`
(`python -m palro_sim.humanoid`) and shipped here, so the skeleton, a hardware
adapter or any other process gets the robot's model without the emulator.
"""

from __future__ import annotations

from pathlib import Path

from palro_svc.bus.keys import DEFAULT_ROBOT
from palro_svc.robot.model import RobotModel

URDF_PATH = Path(__file__).with_name("palro.urdf")

# The head and arms: what a free-standing robot lets a hand move in teach mode
# while its legs hold it up, and the joints of the paper's Experiment II.
UPPER_BODY: tuple[str, ...] = (
    "head_pan", "head_tilt",
    "l_shoulder_pitch", "l_shoulder_roll", "l_elbow",
    "r_shoulder_pitch", "r_shoulder_roll", "r_elbow",
)

# The standing pose: knees slightly bent (hip -t, knee +2t, ankle -t keeps
# the torso upright and the soles flat), arms a little out and bent so the
# hands clear the hips.
HOME: dict[str, float] = {
    "head_pan": 0.0, "head_tilt": 0.0,
    "l_shoulder_pitch": 0.0, "l_shoulder_roll": 0.15, "l_elbow": 0.35,
    "r_shoulder_pitch": 0.0, "r_shoulder_roll": 0.15, "r_elbow": 0.35,
    "l_hip_yaw": 0.0, "l_hip_roll": 0.0, "l_hip_pitch": -0.25,
    "l_knee": 0.5, "l_ankle_pitch": -0.25, "l_ankle_roll": 0.0,
    "r_hip_yaw": 0.0, "r_hip_roll": 0.0, "r_hip_pitch": -0.25,
    "r_knee": 0.5, "r_ankle_pitch": -0.25, "r_ankle_roll": 0.0,
}


def load_model(robot_id: str = DEFAULT_ROBOT, **kw) -> RobotModel:
    """The humanoid's model: limits from palro.urdf, home = HOME; `kw` as
    `RobotModel` takes them (e.g. `backend=`, the name it is served under)."""
    return RobotModel.from_urdf(URDF_PATH.read_text(), robot_id, home=HOME, **kw)
