"""The PyBullet emulator behind the generic `RobotBackend` interface.

With `palro_sim.scene` (the ground, URDF loading and camera it shares with
the render worker and `palro_sim.replay`) this is the only code that drives
PyBullet's physics. Every call names its
physics client (`physicsClientId`), so several emulated robots can live in
one process, and the control and safety logic stays plain numpy elsewhere.

Control: the servos are PyBullet's constraint-based POSITION_CONTROL motors,
bounded by the URDF effort, so a joint that is asked for more than its servo
can give simply lags (as a real servo does) instead of exploding. Teach mode
turns the servos of the teach joints into weak velocity-0 motors, i.e. gear
friction and drag, that gravity and a hand can overcome, while the other
joints stay position-controlled (a free-standing robot keeps standing on its
legs); `set_guide` plays the hand.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
import pybullet as p

from palro_sim.scene import joint_indices, load_urdf, make_ground
from palro_svc.robot.backend import BackendOptions, Measured, RobotBackend
from palro_svc.robot.camera import Camera
from palro_svc.robot.model import RobotModel
from palro_svc.robot.palro import UPPER_BODY, load_model


# Position-motor gains of PyBullet's implicit servo (dimensionless: the
# fraction of the position error corrected per step, and the weight of the
# velocity error). Tuned so a 1 rad step settles within ~0.2 s without
# overshoot and the standing robot does not chatter; see sim/README.md.
POSITION_GAIN = 0.5
VELOCITY_GAIN = 1.0
# Teach mode: servo gearbox friction that a hand (or gravity on a raised arm,
# ~0.1 N·m) overcomes easily, but that stops a joint drifting on its own,
# plus the viscous drag of back-driving the gears. Both are the force bound
# of a velocity-0 motor (F = friction + damping * |v|), which is implicit, so
# it can stop a joint but never reverse it, whatever the link's inertia.
# Without the drag, an arm let go from horizontal swings into its end stop
# at full speed and knocks the free-standing robot over.
COMPLIANT_FRICTION = 0.01  # N·m
COMPLIANT_DAMPING = 0.03   # N·m·s/rad
# The virtual hand of `set_guide`: PyBullet's implicit position motor on the
# teach joints, toward the guide pose, its torque bounded like a gentle hand.
# The motor asks for the velocity GUIDE_POSITION_GAIN * error / dt, so the
# hand closes a gap with a time constant of dt / gain (~0.04 s at 240 Hz).
# Implicit, it is stable whatever a joint's effective inertia (an explicit
# spring-damper made the free forearm blow up when it pulled a shoulder).
GUIDE_POSITION_GAIN = 0.1
GUIDE_MAX_TORQUE = 0.5     # N·m
# Ground and soles: rubber on a floor.
FRICTION = 1.0
# Solver: with feet on the floor every iteration costs a pass over all
# contact, motor and limit rows, so the iteration count sets the stepping
# speed. 20 keeps the standing torso steady to ~0.02 rad through arm shakes
# (50, PyBullet's default, is 2x slower for no visible gain); pyramid
# friction instead of the friction cone saves another ~20 %.
SOLVER_ITERATIONS = 20
# PyBullet's URDF joint limits are soft constraints: a falling robot drives a
# joint up to ~0.07 rad past its limit. Hard end stops instead: after every
# physics step a joint found past its limit is put back on it, its velocity
# into the stop removed (an inelastic end stop), so the physical and the
# reported angles never pass the limits (issue 13: goal 0.002 rad).
LIMIT_SLACK = 0.0  # rad of overshoot tolerated before a joint is put back
# The joints a free-standing robot makes compliant in teach mode are
# UPPER_BODY: the instructor moves the head and arms while the legs hold the
# robot up, as on a real PALRO. A pinned robot cannot fall, so there every joint is.


class PyBulletBackend(RobotBackend):
    """One emulated humanoid on a flat floor.

    `model` defaults to `palro_svc.robot.palro.load_model()`; its `urdf` text is what
    PyBullet loads. The robot spawns in `start_pose` (default: the model's
    home pose) with its lowest point on the floor, or with its torso pinned in
    the air when `fixed_base` is set.

    `teach_joints` names the joints that `set_compliant(True)` makes
    back-drivable; the rest keep following `command()`. None means every
    joint when `fixed_base` is set, else `UPPER_BODY` (head and arms).
    """

    simulated = True

    @classmethod
    def from_options(cls, options: BackendOptions) -> "PyBulletBackend":
        """`palro sim --backend pybullet` (registered in pyproject.toml)."""
        return cls(
            load_model(options.robot_id, backend=options.backend),
            physics_hz=options.rate_hz,
            fixed_base=options.fixed_base,
            gui=options.gui,
            teach_joints=options.teach_joints,
        )

    def __init__(
        self,
        model: RobotModel | None = None,
        *,
        physics_hz: float = 240.0,
        fixed_base: bool = False,
        gui: bool = False,
        seed: int = 0,
        start_pose: Sequence[float] | None = None,
        upright_threshold: float = 0.5,
        teach_joints: Sequence[str] | None = None,
    ):
        if model is None:
            model = load_model()
        if not model.urdf:
            raise ValueError("the robot model carries no URDF text to load")
        if physics_hz <= 0:
            raise ValueError("physics_hz must be positive")
        self.model = model
        self._teach = _teach_mask(model, teach_joints, fixed_base)  # (N,) bool
        self.physics_dt = 1.0 / float(physics_hz)
        self.upright_threshold = float(upright_threshold)
        self.fixed_base = fixed_base
        self.gui = gui
        # PyBullet itself is deterministic; the generator is for any
        # randomised perturbation a caller wants to be reproducible.
        self.rng = np.random.default_rng(seed)

        pose = model.home if start_pose is None else np.asarray(start_pose, dtype=float)
        if pose.shape != (model.n,):
            raise ValueError(f"start_pose has {pose.shape} values, the robot has {model.n} joints")

        self._cid = p.connect(p.GUI if gui else p.DIRECT)
        if self._cid < 0:
            raise RuntimeError("could not start a PyBullet physics client")
        self._closed = False
        self._renderer = None   # palro_sim.render_process.RenderProcess, on first render
        self._snapshot = None   # (q, base position, base orientation) at the last read()
        try:
            self._build(pose)
        except BaseException:
            self.close()  # do not leak the physics client
            raise

    def _build(self, pose: np.ndarray) -> None:
        cid, model, gui = self._cid, self.model, self.gui
        p.resetSimulation(physicsClientId=cid)
        p.setGravity(0, 0, -9.81, physicsClientId=cid)
        p.setPhysicsEngineParameter(
            fixedTimeStep=self.physics_dt, numSolverIterations=SOLVER_ITERATIONS,
            enableConeFriction=0, physicsClientId=cid,
        )
        if gui:
            p.configureDebugVisualizer(p.COV_ENABLE_GUI, 1, physicsClientId=cid)

        self._ground = self._make_ground()
        self._body = self._load_robot()
        self._joints = self._joint_indices()
        self._effort = np.array([j.max_effort for j in model.joints])
        n = model.n
        self._kp = np.full(n, POSITION_GAIN)
        self._kd = np.full(n, VELOCITY_GAIN)
        self._zeros = [0.0] * n
        self._teach_idx = np.flatnonzero(self._teach)    # model order
        self._stiff_idx = np.flatnonzero(~self._teach)
        self._spawn(pose)
        self._target = pose.copy()
        self._compliant = False
        self._guide: np.ndarray | None = None  # (N,) rad; only while compliant
        self._sliders: list[int] = []           # one per teach joint, GUI only
        self._steps = 0          # physics steps taken
        self._lower, self._upper = model.lower, model.upper
        self._time = 0.0         # robot time asked for by advance(), s
        self._send_position(self._target)
        self._end_stops()

    # -- set-up ---------------------------------------------------------------
    def _make_ground(self) -> int:
        ground = make_ground(self._cid)
        p.changeDynamics(ground, -1, lateralFriction=FRICTION, restitution=0.0, physicsClientId=self._cid)
        return ground

    def _load_robot(self) -> int:
        return load_urdf(self._cid, self.model.urdf, fixed_base=self.fixed_base)

    def _joint_indices(self) -> list[int]:
        cid, body = self._cid, self._body
        idx = joint_indices(cid, body, self.model.names)
        for link in self._links():
            p.changeDynamics(body, link, lateralFriction=FRICTION, restitution=0.0, physicsClientId=cid)
        return idx

    def _spawn(self, pose: np.ndarray) -> None:
        cid, body = self._cid, self._body
        for j, q in zip(self._joints, pose):
            p.resetJointState(body, j, float(q), 0.0, physicsClientId=cid)
        p.resetBasePositionAndOrientation(body, [0, 0, 1.0], [0, 0, 0, 1], physicsClientId=cid)
        lowest = self.aabb()[0][2]
        # Free-standing: the lowest point (the soles) just on the floor, so the
        # robot settles without a drop. Pinned: the soles clear the floor.
        clearance = 0.02 if self.fixed_base else 0.0005
        p.resetBasePositionAndOrientation(
            body, [0, 0, 1.0 - lowest + clearance], [0, 0, 0, 1], physicsClientId=cid,
        )

    # -- RobotBackend -----------------------------------------------------------
    def read(self) -> Measured:
        cid, body = self._cid, self._body
        states = p.getJointStates(body, self._joints, physicsClientId=cid)
        pos = np.array([s[0] for s in states])
        vel = np.array([s[1] for s in states])
        # The motor's torque: the servo's, or in teach mode the gear friction
        # or the virtual hand's.
        eff = np.array([s[3] for s in states])
        _, quat = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        return Measured(position=pos, velocity=vel, effort=eff, torso_tilt=_tilt(quat))

    def command(self, position: np.ndarray) -> None:
        """Position targets for the servos. While compliant only the stiff
        (non-teach) joints take theirs, so the legs can hold or track; the
        teach joints belong to the hand, and leaving teach holds them
        wherever it left them."""
        target = np.asarray(position, dtype=float)
        if target.shape != (self.model.n,):
            raise ValueError(f"command has {target.shape} values, the robot has {self.model.n} joints")
        if self._compliant:
            stiff = self._stiff_idx
            self._target[stiff] = target[stiff]
            self._send_position(self._target, stiff)
            return
        self._target = target.copy()
        self._send_position(target)

    def set_compliant(self, compliant: bool) -> None:
        if compliant == self._compliant:
            return
        self._compliant = compliant
        teach = self._teach_idx
        if compliant:
            # Only the teach joints go slack; the others keep their targets.
            self._send_slack()
            if self.gui:
                self._make_sliders()
        else:
            # The hand lets go with teach mode: a later teach starts hands-off.
            self._guide = None
            self._remove_sliders()
            # Hold the teach joints where the hand left them (no jump back to
            # an old target); the stiff ones keep the target they track.
            self._target[teach] = self.read().position[teach]
            self._send_position(self._target)

    def advance(self, dt: float) -> None:
        """Step the physics by whole steps, carrying any remainder of `dt`
        into the next call so robot time never drifts from the caller's."""
        if dt < 0:
            raise ValueError("dt must not be negative")
        self._time += dt
        # Counting whole steps against the total (not subtracting per call)
        # keeps float rounding from accumulating; 1e-6 forgives it.
        due = int(math.floor(self._time / self.physics_dt + 1e-6)) - self._steps
        cid = self._cid
        for _ in range(max(due, 0)):
            if self._sliders:
                self._follow_sliders()
            elif self._compliant and self._guide is None:
                self._send_slack()
            p.stepSimulation(physicsClientId=cid)
            self._end_stops()
            self._steps += 1

    def render_png(self, width: int, height: int, yaw: float, pitch: float, distance: float) -> bytes:
        """A picture from a camera orbiting the robot (`palro_svc.robot.camera.Camera`),
        by the CPU tiny renderer.

        Drawn by a worker process (palro_sim.render_worker) from the pose of
        the last physics step: PyBullet holds the GIL while it draws, and
        this touches no PyBullet state here, so the node may call it from a
        thread of its own while the control loop runs. One call at a time."""
        from palro_sim.render_process import RenderProcess
        from palro_svc.errors import PalroError

        camera = Camera(width, height, yaw, pitch, distance)
        q, base, orn = self._snapshot
        if self._renderer is None:
            self._renderer = RenderProcess(self.model.urdf, self.model.names, self.fixed_base)
        try:
            return self._renderer.render(q, base, orn, camera)
        except (OSError, RuntimeError, ValueError) as exc:
            raise PalroError(f"the render failed: {exc}") from None

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            if self._renderer is not None:
                self._renderer.close()
            p.disconnect(physicsClientId=self._cid)

    # -- extras ------------------------------------------------------------------
    def set_guide(self, position: Sequence[float] | None) -> None:
        """Where the virtual demonstrator's hand pulls the joints while
        compliant (None: hands off), all N values; only the teach joints
        feel it. Ignored while stiff, and forgotten when teach mode ends."""
        if position is None:
            self._guide = None
            if self._compliant and not self._sliders:
                self._send_slack()
            return
        guide = np.asarray(position, dtype=float)
        if guide.shape != (self.model.n,):
            raise ValueError(f"guide has {guide.shape} values, the robot has {self.model.n} joints")
        if not self._compliant:
            return
        self._guide = np.clip(guide, self.model.lower, self.model.upper)
        if not self._sliders:
            self._send_hand(self._guide[self._teach_idx])

    def base_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """The torso frame in the world: position (3,) m and quaternion
        (x, y, z, w)."""
        cid, body = self._cid, self._body
        com_pos, com_orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        # PyBullet reports the base's centre of mass; undo the inertial offset.
        local_pos, local_orn = p.getDynamicsInfo(body, -1, physicsClientId=cid)[3:5]
        inv_pos, inv_orn = p.invertTransform(local_pos, local_orn)
        pos, orn = p.multiplyTransforms(com_pos, com_orn, inv_pos, inv_orn)
        return np.array(pos), np.array(orn)

    def aabb(self) -> tuple[np.ndarray, np.ndarray]:
        """The robot's axis-aligned bounding box in the world, (low, high), m."""
        cid, body = self._cid, self._body
        boxes = [p.getAABB(body, link, physicsClientId=cid) for link in self._links()]
        return np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)

    def total_mass(self) -> float:
        """The mass PyBullet simulates, kg (a check on the URDF import)."""
        cid, body = self._cid, self._body
        return float(sum(p.getDynamicsInfo(body, link, physicsClientId=cid)[0] for link in self._links()))

    @property
    def compliant(self) -> bool:
        return self._compliant

    @property
    def teach_joints(self) -> tuple[str, ...]:
        """The joints that teach mode makes compliant, in model order."""
        return tuple(self.model.names[i] for i in self._teach_idx)

    @property
    def sim_time(self) -> float:
        """Robot time simulated so far, s (whole physics steps)."""
        return self._steps * self.physics_dt

    def __enter__(self) -> "PyBulletBackend":
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- internals -----------------------------------------------------------------
    def _end_stops(self) -> None:
        """Hard joint limits (see LIMIT_SLACK), and the pose for render_png."""
        cid, body = self._cid, self._body
        states = p.getJointStates(body, self._joints, physicsClientId=cid)
        q = np.fromiter((s[0] for s in states), float, len(states))
        over, under = q > self._upper + LIMIT_SLACK, q < self._lower - LIMIT_SLACK
        if over.any() or under.any():
            for k in np.flatnonzero(over | under):
                limit = self._upper[k] if over[k] else self._lower[k]
                v = min(states[k][1], 0.0) if over[k] else max(states[k][1], 0.0)
                p.resetJointState(body, self._joints[k], float(limit), float(v), physicsClientId=cid)
                q[k] = limit
        base, orn = p.getBasePositionAndOrientation(body, physicsClientId=cid)
        self._snapshot = (q, base, orn)

    def _links(self) -> range:
        # -1 is the base (torso).
        return range(-1, p.getNumJoints(self._body, physicsClientId=self._cid))

    def _send_position(self, target: np.ndarray, which: np.ndarray | None = None) -> None:
        """Position targets for the joints `which` (model indices; None: all)."""
        # One array call for all joints: the per-step cost that sets the
        # real-time factor.
        if which is None:
            joints, kp, kd, effort, zeros = self._joints, self._kp, self._kd, self._effort, self._zeros
        else:
            joints = [self._joints[i] for i in which]
            kp, kd, effort, target = self._kp[which], self._kd[which], self._effort[which], target[which]
            zeros = [0.0] * len(joints)
        if not joints:
            return
        p.setJointMotorControlArray(
            self._body, joints, p.POSITION_CONTROL,
            targetPositions=target.tolist(), targetVelocities=zeros,
            forces=effort.tolist(), positionGains=kp.tolist(),
            velocityGains=kd.tolist(), physicsClientId=self._cid,
        )

    def _send_slack(self) -> None:
        """The teach joints' servos as back-driven gears: a velocity-0 motor
        bounded by friction plus drag at the joints' present velocity, so
        weak that gravity or a hand moves the joint. Sent every step."""
        cid, body = self._cid, self._body
        joints = [self._joints[i] for i in self._teach_idx]
        v = np.array([s[1] for s in p.getJointStates(body, joints, physicsClientId=cid)])
        p.setJointMotorControlArray(
            body, joints, p.VELOCITY_CONTROL, targetVelocities=[0.0] * len(joints),
            forces=(COMPLIANT_FRICTION + COMPLIANT_DAMPING * np.abs(v)).tolist(),
            physicsClientId=cid,
        )

    def _send_hand(self, pose: np.ndarray) -> None:
        """The virtual hand on the teach joints, toward `pose` (one value per
        teach joint): a soft position motor bounded by GUIDE_MAX_TORQUE."""
        teach = self._teach_idx
        p.setJointMotorControlArray(
            self._body, [self._joints[i] for i in teach], p.POSITION_CONTROL,
            targetPositions=pose.tolist(), targetVelocities=[0.0] * len(teach),
            forces=[GUIDE_MAX_TORQUE] * len(teach),
            positionGains=[GUIDE_POSITION_GAIN] * len(teach),
            velocityGains=[1.0] * len(teach), physicsClientId=self._cid,
        )

    def _follow_sliders(self) -> None:
        pose = np.array([p.readUserDebugParameter(s, physicsClientId=self._cid) for s in self._sliders])
        self._send_hand(pose)

    def _make_sliders(self) -> None:
        # One slider per teach joint, starting where the joint is, so the
        # hand holds the pose until someone drags a slider.
        q = self.read().position
        self._sliders = [
            p.addUserDebugParameter(
                self.model.joints[i].name, self.model.joints[i].lower, self.model.joints[i].upper,
                float(q[i]), physicsClientId=self._cid,
            )
            for i in self._teach_idx
        ]

    def _remove_sliders(self) -> None:
        if self._sliders:
            p.removeAllUserParameters(physicsClientId=self._cid)
            self._sliders = []


def _teach_mask(model: RobotModel, names: Sequence[str] | None, fixed_base: bool) -> np.ndarray:
    """(N,) bool: which joints teach mode makes compliant."""
    if names is None:
        if fixed_base:
            return np.ones(model.n, dtype=bool)
        names = [n for n in UPPER_BODY if n in model.names]
    elif isinstance(names, str):
        # A bare string would be read as a sequence of one-letter names.
        raise ValueError(f"teach_joints must be a sequence of joint names, not the string {names!r}")
    unknown = [n for n in names if n not in model.names]
    if unknown:
        raise ValueError(
            f"unknown teach joint(s) {', '.join(map(repr, unknown))}; "
            f"joints are: {', '.join(model.names)}"
        )
    if not names:
        raise ValueError("teach_joints is empty: teach mode needs at least one compliant joint")
    mask = np.zeros(model.n, dtype=bool)
    mask[[model.names.index(n) for n in names]] = True
    return mask


def _tilt(quat: Sequence[float]) -> float:
    """Angle between the torso's z axis and the world vertical, rad."""
    x, y, _, _ = quat
    # The (2, 2) entry of the rotation matrix is the cosine of that angle.
    return float(math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (x * x + y * y)))))
