"""What the viewer draws, in rerun: the only module that imports rerun.

Entities (one recording per view, so one robot per view):

    robot/...            the robot from its URDF, posed from joints/state
    target/...           the same URDF again, translucent: the joint targets
    tf/robot/<joint>     per-joint transforms (tf/target/<joint> for the ghost)
    joints/<joint>/state, joints/<joint>/target   time series of the joints that move
    learning/...         rewards (points), trial success and success rate (Figure 5 (a))
    status/...           text panels: robot, generator, coordinator, recorder
    events               a log: rewards, utterances, trials, takes

Timelines: `time` (the messages' own stamps) for the live view and a take's
`take_time`; rerun adds `log_time` itself.
"""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Sequence

import numpy as np
import rerun as rr
import rerun.blueprint as rrb
import rerun.urdf as rru

from palro_svc.errors import BadRequest
from palro_svc.viewer import view_url

GHOST = (90, 200, 255, 70)  # translucent: the robot shows through its targets
BACKGROUND = (28, 32, 40)  # dark, so that the robot's light grey stands out
STATE_COLOR = (235, 235, 235)
TARGET_COLOR = (90, 200, 255)
# A joint is redrawn when it moved more than this since it was last logged:
# well under what a person sees, well above sensor noise.
POSE_EPS_RAD = 1e-3
# Geometry archetypes of the URDF loader, by URDF geometry element.
_ARCHETYPES = {"box": rr.Boxes3D, "cylinder": rr.Cylinders3D, "sphere": rr.Ellipsoids3D}


def rerun_version() -> str:
    return rr.__version__


# The SDK sends what was logged every FLUSH_S, one chunk per entity: the web
# viewer's cost is per chunk, and at rerun's default 0.2 s a browser on a
# software rasteriser fell minutes behind a robot moving all its joints.
FLUSH_S = 0.5


def new_recording(app: str, recording_id: str | None = None) -> rr.RecordingStream:
    return rr.RecordingStream(app, recording_id=recording_id,
                              batcher_config=rr.ChunkBatcherConfig(flush_tick=FLUSH_S))


def _visuals(urdf_text: str) -> list[tuple[str, int, str]]:
    """(link, index, geometry kind) of each <visual>, as the loader names them."""
    out = []
    for link in ET.fromstring(urdf_text).iter("link"):
        for i, vis in enumerate(link.findall("visual")):
            geom = vis.find("geometry")
            kind = geom[0].tag if geom is not None and len(geom) else ""
            out.append((link.get("name"), i, kind))
    return out


class RobotScene:
    """The robot and its ghost in one recording; poses logged only where they changed."""

    def __init__(self, rec: rr.RecordingStream, urdf_text: str, joint_names: Sequence[str],
                 ghost: bool = True):
        if not urdf_text.strip():
            raise BadRequest("this robot describes no URDF: there is nothing to draw")
        self.rec = rec
        self.names = list(joint_names)
        # The loader reads a file; the description carries the text.
        with tempfile.TemporaryDirectory(prefix="palro-view-") as d:
            path = Path(d) / "robot.urdf"
            path.write_text(urdf_text)
            try:
                self.trees = {"robot": rru.UrdfTree.from_file_path(path, "robot",
                                                                   static_transform_entity_path="tf_static/robot")}
                if ghost:
                    self.trees["target"] = rru.UrdfTree.from_file_path(
                        path, "target", frame_prefix="target/", static_transform_entity_path="tf_static/target")
            except Exception as exc:  # the loader raises its own ValueError/RuntimeError
                raise BadRequest(f"the robot's URDF cannot be drawn: {exc}") from exc
        for tree in self.trees.values():
            tree.log_to_recording(rec)
        self.urdf_name = self.trees["robot"].name  # the loader's entities: robot/<urdf name>/...
        self._paint(urdf_text, ghost)
        self.joints = {}
        for which, tree in self.trees.items():
            for name in self.names:
                joint = tree.get_joint_by_name(name)
                if joint is not None:
                    self.joints[(which, name)] = (joint, joint.limit_lower, joint.limit_upper)
        self._last: dict[str, np.ndarray] = {}

    def _paint(self, urdf_text: str, ghost: bool) -> None:
        # rerun draws boxes and cylinders as wireframes unless told otherwise;
        # the robot is solid, the ghost solid and translucent.
        for link, i, kind in _visuals(urdf_text):
            arch = _ARCHETYPES.get(kind)
            if arch is None:
                continue
            self.rec.log(f"robot/{self.urdf_name}/visual_geometries/{link}/visual_{i}",
                         arch.from_fields(fill_mode="solid"), static=True)
            if ghost:
                self.rec.log(f"target/{self.urdf_name}/visual_geometries/{link}/visual_{i}",
                             arch.from_fields(colors=[GHOST], fill_mode="solid"), static=True)
        if ghost:
            # The ghost's root frame is its own (`target/<root>`): put it where the robot's is.
            root = self.trees["robot"].root_link().name
            self.rec.log("tf_static/ghost_root", rr.Transform3D(parent_frame=root, child_frame=f"target/{root}"),
                         static=True)

    def pose(self, which: str, positions: Sequence[float], force: bool = False) -> int:
        """Log the transforms of the joints of `which` ("robot" or "target")
        that moved since last logged. Returns how many were logged."""
        q = np.asarray(positions, dtype=float)
        last = self._last.get(which)
        changed = np.ones(len(q), bool) if (last is None or force or len(last) != len(q)) \
            else np.abs(q - last) > POSE_EPS_RAD
        if not changed.any():
            return 0
        base = q.copy() if last is None or len(last) != len(q) else last.copy()
        n = 0
        for i in np.flatnonzero(changed):
            if i >= len(self.names):
                break
            item = self.joints.get((which, self.names[i]))
            if item is None:
                continue
            joint, lo, hi = item
            # The loader's own clamping warns on every call; clip here instead.
            value = float(np.clip(q[i], lo, hi)) if hi > lo else float(q[i])
            self.rec.log(f"tf/{which}/{self.names[i]}", joint.compute_transform(value, clamp=False))
            base[i] = q[i]
            n += 1
        self._last[which] = base
        return n


class JointSeries:
    """Time series of the joints that move: one entity per kind (`joints/state`,
    `joints/target`) holding one value per plotted joint, logged only on change
    (or once a second while still, so that a line does not slope across a pause).

    At most MAX_JOINTS joints, the first to move: a choreography moves all
    twenty, which is unreadable in one plot. One entity per kind rather than
    per joint, because the web viewer pays per entity and per chunk: it is what
    a browser without a GPU falls behind on."""

    HOLD_S = 1.0
    EPS = 1e-3
    MAX_JOINTS = 8

    def __init__(self, rec: rr.RecordingStream, names: Sequence[str], prefix: str = "joints"):
        self.rec = rec
        self.names = list(names)
        self.prefix = prefix
        self.plotted: list[int] = []  # joint indices, in the order they started to move
        self._first: dict[tuple[str, int], float] = {}
        self._last: dict[str, tuple[float, np.ndarray]] = {}
        self._styled: dict[str, int] = {}

    def log(self, kind: str, t_s: float, positions: Sequence[float]) -> int:
        q = np.asarray(positions, dtype=float)[:len(self.names)]
        for i, v in enumerate(q):
            first = self._first.setdefault((kind, i), float(v))
            if i not in self.plotted and len(self.plotted) < self.MAX_JOINTS and abs(v - first) > self.EPS:
                self.plotted.append(i)
        if not self.plotted:
            return 0  # nothing has moved since the view started: no plot
        values = q[self.plotted]
        last = self._last.get(kind)
        if (last is not None and len(last[1]) == len(values) and np.abs(values - last[1]).max() <= self.EPS
                and t_s - last[0] < self.HOLD_S):
            return 0
        path = f"{self.prefix}/{kind}"
        if self._styled.get(kind) != len(self.plotted):
            n = len(self.plotted)
            label = "" if kind == "state" else f" {kind}"
            self.rec.log(path, rr.SeriesLines(colors=PALETTE[:n], names=[self.names[i] + label for i in self.plotted],
                                              widths=[2.5 if kind == "state" else 1.0] * n), static=True)
            self._styled[kind] = n
        self.rec.log(path, rr.Scalars(values))
        self._last[kind] = (t_s, values)
        return len(values)


# Distinct line colours, one per plotted joint (state thick, target thin).
PALETTE = [(240, 240, 240), (90, 200, 255), (250, 200, 60), (240, 90, 90), (120, 220, 120), (200, 130, 250),
           (255, 150, 60), (60, 220, 210)]


def set_time(rec: rr.RecordingStream, stamp_ns: int, timeline: str = "time") -> None:
    rec.set_time(timeline, timestamp=np.datetime64(int(stamp_ns), "ns"))


def set_seconds(rec: rr.RecordingStream, seconds: float, timeline: str = "take_time") -> None:
    rec.set_time(timeline, duration=float(seconds))


def text(rec: rr.RecordingStream, path: str, markdown: str) -> None:
    rec.log(path, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN))


def event(rec: rr.RecordingStream, line: str, level: str = "INFO") -> None:
    rec.log("events", rr.TextLog(line, level=level))


def scalar(rec: rr.RecordingStream, path: str, value: float) -> None:
    rec.log(path, rr.Scalars(float(value)))


def style_points(rec: rr.RecordingStream, path: str, color, name: str, size: float = 6.0) -> None:
    rec.log(path, rr.SeriesPoints(colors=[color], names=[name], markers=["circle"], marker_sizes=[size]),
            static=True)


def style_line(rec: rr.RecordingStream, path: str, color, name: str, width: float = 2.0) -> None:
    rec.log(path, rr.SeriesLines(colors=[color], names=[name], widths=[width]), static=True)


def _robot_view(name: str, urdf_name: str, eye=(0.42, -0.55, 0.18), target=(0.0, 0.0, -0.07)) -> rrb.Spatial3DView:
    hide = [f"- /{w}/{urdf_name}/collision_geometries/**" for w in ("robot", "target")]
    return rrb.Spatial3DView(
        name=name, origin="/",
        contents=["+ /robot/**", "+ /target/**", *hide],
        background=rrb.Background(kind="SolidColor", color=BACKGROUND),
        eye_controls=rrb.EyeControls3D(position=eye, look_target=target, eye_up=(0.0, 0.0, 1.0)),
        line_grid=rrb.LineGrid3D(visible=True, spacing=0.1, plane=rr.components.Plane3D.XY.with_distance(0.24)),
    )


def live_blueprint(robot: str, urdf_name: str = "palro") -> rrb.Blueprint:
    """The 3D robot on the left (the biggest panel), plots and panels on the right."""
    return rrb.Blueprint(
        rrb.Horizontal(
            _robot_view(f"robot {robot} (ghost: targets)", urdf_name),
            rrb.Vertical(
                rrb.TimeSeriesView(name="joints that move: state (thick) and target (thin)", origin="/joints",
                                   time_ranges=_last_seconds(20)),
                rrb.TimeSeriesView(name="rewards, trial success, success rate (Figure 5 (a))", origin="/learning",
                                   time_ranges=_last_seconds(300)),
                rrb.Horizontal(
                    rrb.TextDocumentView(name="robot", origin="/status/robot"),
                    rrb.TextDocumentView(name="generator", origin="/status/generator"),
                    rrb.TextDocumentView(name="Q-learning", origin="/status/coordinator"),
                    rrb.TextDocumentView(name="recorder", origin="/status/recorder"),
                ),
                rrb.TextLogView(name="events", origin="/events"),
                row_shares=[3, 2, 2, 2],
            ),
            column_shares=[5, 6],
        ),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed"),
        auto_views=False,
    )


def take_blueprint(name: str, rollout: bool, urdf_name: str = "palro") -> rrb.Blueprint:
    views = [_robot_view(f"take {name}" + (" (ghost: the network's rollout)" if rollout else ""), urdf_name)]
    plots = [rrb.TimeSeriesView(name="joints: take (white)" + (" and rollout (blue)" if rollout else ""),
                                origin="/joints")]
    if rollout:
        plots.append(rrb.TextDocumentView(name="fidelity", origin="/status/fidelity"))
    return rrb.Blueprint(
        rrb.Horizontal(*views, rrb.Vertical(*plots, row_shares=[3, 1][:len(plots)]), column_shares=[1, 1]),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.SelectionPanel(state="collapsed"),
        rrb.TimePanel(state="expanded"),
        auto_views=False,
    )


def _last_seconds(seconds: float):
    return rrb.VisibleTimeRange("time", start=rrb.TimeRangeBoundary.cursor_relative(seconds=-seconds),
                                end=rrb.TimeRangeBoundary.cursor_relative())


class Server:
    """rerun's gRPC server (the data, with a memory limit) and its web viewer
    (static files) in this process; with `save`, an .rrd file of the same data."""

    def __init__(self, rec: rr.RecordingStream, grpc_port: int, web_port: int, memory_limit: str,
                 blueprint: rrb.Blueprint, save: Path | None = None):
        try:
            # The page comes from the web port and fetches the data from the
            # gRPC port: a browser on another machine sends its own address as
            # the Origin, which rerun refuses unless allowed (any host, our page).
            server = rr.GrpcServerSink(port=grpc_port, server_memory_limit=memory_limit,
                                       cors_allow_origin=[f"http://*:{web_port}", f"https://*:{web_port}"])
            sinks = [server] + ([rr.FileSink(str(save))] if save is not None else [])
            rec.set_sinks(*sinks, default_blueprint=blueprint)
            self.grpc_uri = server.uri
            rr.serve_web_viewer(web_port=web_port, open_browser=False, connect_to=self.grpc_uri)
        except (RuntimeError, ValueError, OSError) as exc:  # a port in use, a file that cannot be written
            raise BadRequest(f"cannot serve the viewer: {exc}") from exc
        rec.send_blueprint(blueprint)
        self.grpc_port = int(self.grpc_uri.rsplit(":", 1)[1].split("/")[0])
        self.web_port = web_port

    def url(self, host: str) -> str:
        return view_url(host, self.web_port, self.grpc_port)
