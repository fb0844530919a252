"""What the visualizer node publishes (issue 17), as a pure class: agent states in, standard ROS 2
messages out (no node, no transport), so that Foxglove or RViz can draw a run or its recording.

Per tick, for every agent (frames prefixed `<agent_id>/`, as robot_state_publisher's frame_prefix):
  /tf (tf2_msgs/TFMessage)       world -> <agent>/base_link, then every joint of the agent's URDF
                                 (parent link -> child link at the joint's position; fixed joints too)
    leader   base_link = the tractor at P0 = P1 + d e_1, heading phi_0 (X_0 = [x_t1, y_t1, phi_1,
             phi_0, v, dphi_0], models/tractor_trailer.py); hitch_joint = phi_1 - phi_0 (wrapped),
             so trailer_link is at P1 with heading phi_1; the wheel joints at the angle integrated
             (trapezoid rule, over every state received) from the wheel speeds (v -/+ b dphi_0) / r
    follower base_link = X_R = (x_R, y_R, phi_R) on the ground; the URDF's torso 0.34 m above it
             (fixed base_joint, the soles on the ground at the standing posture); the 12 joints at q
  /<agent>/joint_states (sensor_msgs/JointState): the URDF's joint names; followers q and
             qdot = J_E(q) V_h (17), leaders the wheel angles and speeds and the hitch angle and rate
  /formation/markers (visualization_msgs/MarkerArray), frame world: each team's reference
             positions at the tick's time (ns reference, SPHERE_LIST, leader = tractor point first),
             a LINE_LIST joining its leader's trailer point to each follower (ns formation); with the
             first tick and then every simulated second also the planned leader paths (ns
             planned_path, LINE_STRIP of the tractor point) and the obstacles (ns obstacles, CYLINDER)
Once: /<agent>/robot_description (std_msgs/String): the URDF with every link name prefixed (the
biped's with the added root base_link), published transient local by the node.

Rate (deterministic in simulated time): a tick is due at the first state stamp T at or after the
next boundary k / rate; it is emitted once every agent has a state stamped T or later (each agent
drawn at its last state at or before T), whatever order the agents' topics deliver in; with an
agent silent, only when another has MAX_HISTORY states waiting, or at `flush` (counted in
`incomplete_ticks`). A state that is not a finite vector of its role's length,
names an unknown agent or is not newer than that agent's last one is dropped and counted, by reason.
"""
from __future__ import annotations

import collections
import math

import numpy as np

from hybrid_team_control.models.roles import LEADER
from hybrid_team_control.runtime.agent_topics import visualization_topics

from .urdf_frames import RobotTree, yaw_quat

WORLD = "world"
STATIC_PERIOD_S = 1.0               # paths and obstacles are re-sent every simulated second
PATH_STEP_S = 0.25                  # sampling of the planned leader paths
MAX_HISTORY = 1000                  # states an agent may have waiting before a tick goes without a silent one
REFERENCE_CHUNK = 256               # grid times per vectorised reference evaluation
STATE_SIZE = {"leader": 6, "follower": 27}
BASE_JOINT = "base_joint"           # added to the biped description: base_link -> torso
T_TF, T_JOINTS = "tf2_msgs/msg/TFMessage", "sensor_msgs/msg/JointState"
T_MARKERS, T_STRING = "visualization_msgs/msg/MarkerArray", "std_msgs/msg/String"
PALETTE = [(0.12, 0.47, 0.71), (1.0, 0.5, 0.05), (0.17, 0.63, 0.17), (0.84, 0.15, 0.16),
           (0.58, 0.4, 0.74), (0.55, 0.34, 0.29)]
_TWO_PI = 2.0 * math.pi


def _wrap(a: float) -> float:
    return (a + math.pi) % _TWO_PI - math.pi


def _stamp_ns(stamp) -> int:
    sec, nsec = int(stamp.sec), int(stamp.nanosec)
    if sec < 0 or not 0 <= nsec < 1_000_000_000:
        raise ValueError(f"stamp {sec} s {nsec} ns")
    return sec * 1_000_000_000 + nsec


class _Messages:
    """Constructors of the message types the visualizer builds (one backend's light classes)."""

    def __init__(self, message_class):
        m = message_class
        self.Time, self.Header = m("builtin_interfaces/msg/Time"), m("std_msgs/msg/Header")
        self.Vector3, self.Quaternion = m("geometry_msgs/msg/Vector3"), m("geometry_msgs/msg/Quaternion")
        self.Transform, self.TransformStamped = m("geometry_msgs/msg/Transform"), m("geometry_msgs/msg/TransformStamped")
        self.TFMessage, self.JointState, self.String = m(T_TF), m(T_JOINTS), m(T_STRING)
        self.Point, self.Pose = m("geometry_msgs/msg/Point"), m("geometry_msgs/msg/Pose")
        self.ColorRGBA, self.Marker, self.MarkerArray = m("std_msgs/msg/ColorRGBA"), m("visualization_msgs/msg/Marker"), m(T_MARKERS)

    def time(self, t_ns: int):
        return self.Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)

    def transform(self, header, child: str, xyz: tuple, quat: tuple):
        return self.TransformStamped(
            header=header, child_frame_id=child,
            transform=self.Transform(translation=self.Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
                                     rotation=self.Quaternion(x=quat[0], y=quat[1], z=quat[2], w=quat[3])))

    def constant_part(self, joint):
        """What a joint's transform keeps at every position, built once and shared by every tick's
        message (never modified): a fixed joint's Transform, a revolute joint's translation."""
        if joint.type == "fixed":
            xyz, quat = joint.transform()
            return self.Transform(translation=self.Vector3(x=xyz[0], y=xyz[1], z=xyz[2]),
                                  rotation=self.Quaternion(x=quat[0], y=quat[1], z=quat[2], w=quat[3]))
        if joint.type == "prismatic":
            return None
        return self.Vector3(x=joint.xyz[0], y=joint.xyz[1], z=joint.xyz[2])

    def joint_transform(self, header, child: str, joint, const, position: float):
        """The TransformStamped of a joint at `position`, reusing its constant part."""
        if joint.type == "fixed":
            return self.TransformStamped(header=header, child_frame_id=child, transform=const)
        if const is None:
            return self.transform(header, child, *joint.transform(position))
        q = joint.transform(position)[1]
        return self.TransformStamped(header=header, child_frame_id=child, transform=self.Transform(
            translation=const, rotation=self.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3])))

    def color(self, team: int, alpha: float = 1.0, scale: float = 1.0):
        r, g, b = PALETTE[(team - 1) % len(PALETTE)]
        return self.ColorRGBA(r=r * scale, g=g * scale, b=b * scale, a=alpha)


class _Robot:
    """One agent type's description: its tree (with base_link as root), the joints published."""

    def __init__(self, tree: RobotTree, joint_names: list):
        if tree.root != "base_link":
            raise ValueError(f"{tree.where}: root link {tree.root!r}, expected base_link")
        self.tree, self.joint_names = tree, list(joint_names)
        self.joints = tree.joints


def leader_robot(hitch: float) -> _Robot:
    """The tractor-trailer's URDF, checked against the model's hitch length d."""
    tree = RobotTree.packaged("tractor_trailer.urdf")
    names = [j.name for j in tree.movable]
    if "hitch_joint" not in names or "trailer_link" not in tree.links:
        raise ValueError(f"{tree.where}: expected a hitch_joint and a trailer_link")
    (x, y, _), _ = tree.link_pose("trailer_link", {"hitch_joint": 0.0})
    if abs(math.hypot(x, y) - hitch) > 1e-9 or x > 0:
        raise ValueError(f"{tree.where}: trailer_link is {math.hypot(x, y):g} m from base_link, "
                         f"the model's hitch length d is {hitch:g} m")
    return _Robot(tree, names)


def follower_robot() -> _Robot:
    """The biped's URDF under a base_link on the ground (the soles on it at the standing posture);
    joint names in the paper's order q1..q12."""
    from hybrid_team_control.models.biped import PIN_OF_PAPER
    from hybrid_team_control.models.params import load_biped
    tree = RobotTree.packaged("biped.urdf")
    movable = [j.name for j in tree.movable]
    if len(movable) != 12:
        raise ValueError(f"{tree.where}: {len(movable)} movable joints, expected 12")
    names = [movable[int(PIN_OF_PAPER[k])] for k in range(12)]
    standing = dict(zip(names, load_biped().standing_posture))
    soles = [tree.link_pose(link, standing)[0][2] for link in tree.links if link.endswith("sole")]
    height = -min(soles) if soles else 0.0
    return _Robot(tree.with_root("base_link", BASE_JOINT, (0.0, 0.0, height)), names)


class _Track:
    """One agent: its frames and the states received since the last tick (t_ns, X, wheel angles)."""

    def __init__(self, spec, robot: _Robot, m: _Messages):
        self.id, self.team, self.index, self.role = spec.agent_id, spec.team, spec.index, spec.role
        self.prefix = f"{self.id}/"
        self.robot = robot
        self.base = self.prefix + "base_link"
        self.frames = [(j, self.prefix + j.parent, self.prefix + j.child, m.constant_part(j)) for j in robot.joints]
        self.hist = collections.deque()
        self.wheels = (0.0, 0.0)
        self.last_speeds = None

    def at(self, t_ns: int):
        """The last entry stamped at or before t_ns, or None."""
        best = None
        for e in self.hist:
            if e[0] > t_ns:
                break
            best = e
        return best

    def prune(self, t_ns: int) -> None:
        """Keep the last entry at or before t_ns and all later ones."""
        while len(self.hist) > 1 and self.hist[1][0] <= t_ns:
            self.hist.popleft()


class Visualizer:
    """States in (`on_state`, `on_message`), (topic, message) pairs out; `robot_descriptions()`
    once, `flush()` at the end. `agents`: objects with agent_id, team, index, role (the scenario's
    AgentSpec); `plan`: the scenario's FormationPlan (references, paths, obstacles); `duration`: the
    run's length [s] (the planned paths); `rate`: ticks per simulated second; `message_class`:
    type name -> message class (default: the light classes of transport.cdr, both backends')."""

    def __init__(self, agents, plan, duration: float, rate: float = 30.0, message_class=None,
                 grid: float | None = None):
        from hybrid_team_control.models.params import load_tractor_trailer
        if not (isinstance(rate, (int, float)) and math.isfinite(rate) and rate > 0):
            raise ValueError(f"visualization rate {rate!r}: expected a positive number of Hz")
        if message_class is None:
            from hybrid_team_control.transport.cdr import message_class
        self.m = _Messages(message_class)
        self.rate, self.plan, self.duration = float(rate), plan, float(duration)
        self.grid, self._ref_chunk = grid, None        # the states' time step (the control period)
        p = load_tractor_trailer()
        self.d, self.b, self.r = p.d, p.b, p.r
        roles = {a.role for a in agents}
        robots = {LEADER: leader_robot(self.d) if LEADER in roles else None,
                  "follower": follower_robot() if roles - {LEADER} else None}
        self.tracks = {a.agent_id: _Track(a, robots[a.role if a.role == LEADER else "follower"], self.m)
                       for a in agents}
        if not self.tracks:
            raise ValueError("visualizer: no agents")
        self.teams = sorted({t.team for t in self.tracks.values()})
        self._biped = None
        if robots["follower"] is not None:            # J_E of the joint rates (and its kernels) now,
            from hybrid_team_control.models.biped import Biped    # not at the first tick
            self._biped = Biped()
        self.next_ns = 0                              # the next tick boundary
        self._k = 0
        self._static_due_ns = 0
        self._paths = self._planned_paths()
        self.stats = {"ticks": 0, "incomplete_ticks": 0, "states": 0, "dropped": {}}

    @classmethod
    def from_scenario(cls, sc, rate: float | None = None, message_class=None) -> "Visualizer":
        """The visualizer of a scenario (its visualization.rate unless `rate` is given)."""
        return cls(sc.agents, sc.plan(), sc.duration, rate or sc.visualization.rate, message_class,
                   grid=sc.control_period)

    def topics(self) -> list:
        """(topic, type) of everything this visualizer publishes."""
        return visualization_topics(list(self.tracks))

    def robot_descriptions(self) -> list:
        """(/<agent>/robot_description, String) per agent: the URDF with its links prefixed."""
        return [(f"/{tr.id}/robot_description", self.m.String(data=tr.robot.tree.prefixed_text(tr.prefix)))
                for tr in self.tracks.values()]

    # ------------------------------------------------------------------ input
    def _drop(self, reason: str) -> list:
        d = self.stats["dropped"]
        d[reason] = d.get(reason, 0) + 1
        return []

    def on_message(self, agent_id: str, msg) -> list:
        """An AgentState of `agent_id` (its topic's agent; per team, the element's): `on_state` of
        its stamp and state; a message that does not read as one is dropped and counted."""
        try:
            if getattr(msg, "agent_id", agent_id) != agent_id:
                return self._drop("wrong_agent")
            t_ns = _stamp_ns(msg.header.stamp)
            state = np.asarray(msg.state, dtype=float)
        except (AttributeError, TypeError, ValueError, OverflowError):
            return self._drop("malformed")
        return self.on_state(agent_id, t_ns, state)

    def on_state(self, agent_id: str, t_ns: int, state) -> list:
        """Take one agent's state at simulated time t_ns [ns]; returns the ticks it completes."""
        tr = self.tracks.get(agent_id)
        if tr is None:
            return self._drop("unknown_agent")
        x = np.asarray(state, dtype=float)
        if x.shape != (STATE_SIZE[tr.role if tr.role == LEADER else "follower"],):
            return self._drop("malformed")
        if not math.isfinite(x.sum()) and not np.isfinite(x).all():
            return self._drop("non_finite")
        if tr.hist and t_ns <= tr.hist[-1][0]:
            return self._drop("out_of_order")
        tr.hist.append((int(t_ns), x.copy(), self._wheels(tr, t_ns, x)))
        self.stats["states"] += 1
        if len(tr.hist) > 2 * MAX_HISTORY:
            tr.hist.popleft()                         # bounded, whatever happens to the others
        return self._advance() if t_ns >= self.next_ns or len(tr.hist) >= MAX_HISTORY else []

    def _wheels(self, tr: _Track, t_ns: int, x: np.ndarray):
        """A leader's wheel angles at this state (trapezoid rule over the states received)."""
        if tr.role != LEADER:
            return None
        v, w = float(x[4]), float(x[5])
        speeds = ((v - self.b * w) / self.r, (v + self.b * w) / self.r)
        if tr.last_speeds is not None:
            t0, s0 = tr.last_speeds
            dt = (t_ns - t0) * 1e-9
            tr.wheels = tuple(a + 0.5 * (p + q) * dt for a, p, q in zip(tr.wheels, s0, speeds))
        tr.last_speeds = (t_ns, speeds)
        return tr.wheels + speeds

    # ------------------------------------------------------------------ ticks
    def _boundary(self, k: int) -> int:
        return int(round(k * 1e9 / self.rate))

    def _candidate(self):
        """The first state stamp at or after the next boundary, over every agent (None: none yet)."""
        best = None
        for tr in self.tracks.values():
            for e in tr.hist:
                if e[0] >= self.next_ns:
                    if best is None or e[0] < best:
                        best = e[0]
                    break
        return best

    def _advance(self, final: bool = False) -> list:
        out = []
        while True:
            t = self._candidate()
            if t is None:
                return out
            complete = all(tr.hist and tr.hist[-1][0] >= t for tr in self.tracks.values())
            if not (complete or final or max(len(tr.hist) for tr in self.tracks.values()) >= MAX_HISTORY):
                return out
            out += self._emit(t, complete)
            k = max(self._k + 1, int(t * self.rate / 1e9))
            while self._boundary(k) <= t:
                k += 1
            self._k, self.next_ns = k, self._boundary(k)
            for tr in self.tracks.values():
                tr.prune(t)

    def flush(self) -> list:
        """The ticks still waiting (at the end of a run): emitted with what has arrived."""
        return self._advance(final=True)

    def _emit(self, t_ns: int, complete: bool) -> list:
        """The messages of the tick at t_ns: /tf, each agent's joint states, the markers."""
        m = self.m
        self.stats["ticks"] += 1
        self.stats["incomplete_ticks"] += 0 if complete else 1
        stamp = m.time(t_ns)
        world = m.Header(stamp=stamp, frame_id=WORLD)
        transforms, out, poses = [], [], {}
        for tr in self.tracks.values():
            e = tr.at(t_ns)
            if e is None:
                continue
            base, positions, names, pos, vel, pose = self._agent_state(tr, e)
            poses[tr.id] = pose
            transforms.append(m.transform(world, tr.base, *base))
            headers = {}
            for j, parent, child, const in tr.frames:
                h = headers.get(parent)
                if h is None:
                    h = headers[parent] = m.Header(stamp=stamp, frame_id=parent)
                transforms.append(m.joint_transform(h, child, j, const, positions.get(j.name, 0.0)))
            out.append((f"/{tr.id}/joint_states",
                        m.JointState(header=m.Header(stamp=stamp, frame_id=""), name=names, position=pos,
                                     velocity=vel, effort=[])))
        markers = self._markers(t_ns, world, poses)
        return [("/tf", m.TFMessage(transforms=transforms)), *out,
                ("/formation/markers", m.MarkerArray(markers=markers))]

    def _agent_state(self, tr: _Track, e) -> tuple:
        """(base (xyz, quat), joint positions by name, names, positions, velocities, marker pose) of
        one agent's state entry; the marker pose: the trailer point for a leader, X_R for a biped."""
        _, x, wheels = e
        names = tr.robot.joint_names
        if tr.role == LEADER:
            x1, y1, f1, f0, v, w = (float(c) for c in x)
            p0 = (x1 + self.d * math.cos(f1), y1 + self.d * math.sin(f1), 0.0)
            values = {"left_wheel_joint": (wheels[0], wheels[2]), "right_wheel_joint": (wheels[1], wheels[3]),
                      "hitch_joint": (_wrap(f1 - f0), math.sin(f0 - f1) * v / self.d - w)}
            pos = [values.get(n, (0.0, 0.0))[0] for n in names]
            vel = [values.get(n, (0.0, 0.0))[1] for n in names]
            return (p0, yaw_quat(f0)), dict(zip(names, pos)), names, pos, vel, (x1, y1)
        q = x[:12]
        vel = self._joint_velocity(q, x[15:27])
        pos = q.tolist()
        base = ((float(x[12]), float(x[13]), 0.0), yaw_quat(float(x[14])))
        return base, dict(zip(names, pos)), names, pos, vel, (float(x[12]), float(x[13]))

    def _joint_velocity(self, q, vh) -> list:
        """qdot = J_E(q) V_h (17); empty (unknown) where J_b is singular."""
        try:
            qd = self._biped.joint_velocity(q, vh)
        except (ValueError, FloatingPointError, np.linalg.LinAlgError):
            return []
        return qd.tolist() if np.all(np.isfinite(qd)) else []

    # ------------------------------------------------------------------ markers
    def _planned_paths(self) -> dict:
        """team -> [(x, y)] of its leader's planned tractor point over the run."""
        ts = np.arange(0.0, self.duration + 0.5 * PATH_STEP_S, PATH_STEP_S)
        out = {}
        for i in self.teams:
            r = np.atleast_2d(self.plan.leader_input(i, ts))
            px = r[:, 0] + self.d * np.cos(r[:, 2])
            py = r[:, 1] + self.d * np.sin(r[:, 2])
            out[i] = list(zip(px.tolist(), py.tolist()))
        return out

    def _marker(self, header, ns: str, mid: int, kind: int, scale: tuple, color, points=(), pose=None):
        m = self.m
        return m.Marker(header=header, ns=ns, id=mid, type=kind, action=0,
                        pose=pose or m.Pose(position=m.Point(), orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)),
                        scale=m.Vector3(x=scale[0], y=scale[1], z=scale[2]), color=color, frame_locked=False,
                        points=[m.Point(x=px, y=py, z=pz) for px, py, pz in points])

    def _reference_xy(self, tr: _Track, t) -> np.ndarray:
        """An agent's reference position(s) at t (s, scalar or array): rows (x, y); a leader's is
        its tractor point."""
        if tr.role == LEADER:
            r = np.atleast_2d(self.plan.leader_input(tr.team, t))
            return np.column_stack([r[:, 0] + self.d * np.cos(r[:, 2]), r[:, 1] + self.d * np.sin(r[:, 2])])
        return np.atleast_2d(self.plan.follower_input(tr.team, tr.index, t))[:, :2]

    def _references(self, t_ns: int) -> dict:
        """team -> [(x, y)] of its agents' reference positions at t, leader first. Evaluated in
        chunks on the state grid (`grid` s) ahead of t, one vectorised plan call per agent; a time
        off the grid is evaluated on its own."""
        t = t_ns * 1e-9
        c = self._ref_chunk
        if self.grid and (c is None or not c[0] <= t < c[0] + (REFERENCE_CHUNK - 1) * self.grid):
            ts = t + self.grid * np.arange(REFERENCE_CHUNK)
            c = self._ref_chunk = (t, {tr.id: self._reference_xy(tr, ts) for tr in self.tracks.values()})
        k = 0 if c is None else int(round((t - c[0]) / self.grid))
        on_grid = c is not None and abs(c[0] + k * self.grid - t) < 1e-9
        out = {}
        for tr in self.tracks.values():
            xy = c[1][tr.id][k] if on_grid else self._reference_xy(tr, t)[0]
            out.setdefault(tr.team, []).append((tr.index, (float(xy[0]), float(xy[1]))))
        return {i: [xy for _, xy in sorted(v)] for i, v in out.items()}

    def _markers(self, t_ns: int, header, poses: dict) -> list:
        """The tick's markers (see the module doc): references and team lines, and when due the
        planned paths and obstacles."""
        m, Mk = self.m, self.m.Marker
        out = []
        for i, pts in self._references(t_ns).items():
            out.append(self._marker(header, "reference", i, Mk.SPHERE_LIST, (0.08, 0.08, 0.08), m.color(i, 0.5),
                                    [(x, y, 0.04) for x, y in pts]))
        for i in self.teams:
            members = [tr for tr in self.tracks.values() if tr.team == i and tr.id in poses]
            lead = [tr for tr in members if tr.role == LEADER]
            pts = []
            if lead:
                lx, ly = poses[lead[0].id]
                for tr in members:
                    if tr.role != LEADER:
                        fx, fy = poses[tr.id]
                        pts += [(lx, ly, 0.02), (fx, fy, 0.02)]
            out.append(self._marker(header, "formation", i, Mk.LINE_LIST, (0.01, 0.0, 0.0), m.color(i, 0.8, 0.7), pts))
        if t_ns >= self._static_due_ns:
            self._static_due_ns = t_ns + int(STATIC_PERIOD_S * 1e9)
            out += self._static_markers(header)
        return out

    def _static_markers(self, header) -> list:
        """The planned leader paths (LINE_STRIP) and the obstacles (CYLINDER, 0.3 m high)."""
        m, Mk = self.m, self.m.Marker
        out = [self._marker(header, "planned_path", i, Mk.LINE_STRIP, (0.02, 0.0, 0.0), m.color(i, 0.6),
                            [(x, y, 0.0) for x, y in self._paths[i]]) for i in self.teams]
        for k, ob in enumerate(self.plan.obstacles):
            pose = m.Pose(position=m.Point(x=float(ob.center[0]), y=float(ob.center[1]), z=0.15),
                          orientation=m.Quaternion(x=0.0, y=0.0, z=0.0, w=1.0))
            out.append(self._marker(header, "obstacles", k, Mk.CYLINDER, (2 * ob.radius, 2 * ob.radius, 0.3),
                                    m.ColorRGBA(r=0.5, g=0.5, b=0.5, a=0.8), pose=pose))
        return out
