"""Tool profiles: grips, blend-parameter definitions, posture map, base poses, stance, work target.

A profile is validated as it is read: a missing key, a wrong type, a value out of range or an
unknown key raises `ConfigError` naming the key path (the file loader adds the file name). This
module parses already-loaded tables; reading files is the app's job.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

import numpy as np

from .blend import Clip, clip_from_config
from .blend_params import MEASURES, POINTS, BlendParam, swing_radius
from .config_reader import TableReader
from .errors import ConfigError
from .grip import SLIDE_OUTPUTS, Grip
from .motions import MOTIONS, motion
from .posture_config import check_posture_map, posture_map_from_config
from .posture_map import PostureMap
from .posture_offsets import weights_from_config
from .pivot import PivotParams
from .stepping import SteppingParams
from .rotations import matrix_to_quat, axis_rotation
from .skeleton import DEFAULT_STATURE, Skeleton, build_skeleton

SCHEMA_VERSION = 2
"""2: the optional [provenance] table (how each calibration was made); the calibration procedures write 2."""
PROVENANCE_SECTIONS = ("grip_left", "grip_right", "imu", "posture", "posture_plus")
TOOL_KINDS = ("hammer", "drill", "rag", "bat", "broom", "spade", "axe", "generic")
SIDES = ("left", "right")
# Magnitude bounds of profile vectors, beyond which a value is a typo, not a tool: tool-frame
# offsets (grip, contact) in m, world positions (work target, blend origin, IMU pivot) in m, angles.
TOOL_FRAME_LIMIT_M = 5.0
WORLD_LIMIT_M = 50.0
ANGLE_LIMIT_DEG = 720.0


@dataclass(frozen=True)
class HalfSpec:
    """How one half of the body is blended: posture parameter, its range, the two base clips. A
    profile without the half's table holds it in the `stand` pose (param None): one that moves the
    trunk by the posture vocabulary alone (core.posture_offsets)."""

    param: str | None
    p_min: float
    p_max: float
    pose_min: str
    pose_max: str


@dataclass(frozen=True)
class ToolShape:
    """What the renderer needs to draw the tool, in the tool frame (m)."""

    kind: str
    length: float
    contact: np.ndarray


@dataclass(frozen=True)
class ToolProfile:
    name: str
    description: str
    skeleton: Skeleton
    tool: ToolShape
    grips: dict[str, Grip]
    work_target: np.ndarray
    ankles: np.ndarray          # (2, 3) planted ankle positions, left then right
    foot_yaw: np.ndarray        # (2,) rad
    blend: tuple[BlendParam, ...]
    constants: dict[str, float]
    posture: PostureMap
    upper: HalfSpec
    lower: HalfSpec
    poses: dict[str, Clip]
    smoothing_halflife: float
    lumbar_upper_weight: float
    motions: tuple[str, ...]
    extras: dict = field(default_factory=dict)
    posture_weights: dict | None = None   # per-joint shares of the vocabulary (core.posture_offsets)
    stepping: SteppingParams | None = None   # feet that step (core.stepping); None: always planted
    pivot: PivotParams | None = None       # the back foot's pivot on a swing's finish (core.pivot); None: none
    workspace: object = None        # core.workspace.Workspace: the work re-placed for another body

    @property
    def hands(self) -> tuple[str, ...]:
        return tuple(s for s in SIDES if s in self.grips)


def rpy_quat(rpy_deg: np.ndarray) -> np.ndarray:
    """Quaternion of URDF-style fixed-axis roll, pitch, yaw (deg): R = Rz(yaw) Ry(pitch) Rx(roll)."""
    r, p, y = np.radians(rpy_deg)
    m = axis_rotation(np.array([0, 0, 1.0]), y) @ axis_rotation(np.array([0, 1.0, 0]), p) @ axis_rotation(np.array([1.0, 0, 0]), r)
    return matrix_to_quat(m)


def _slide(gs: TableReader, length: float) -> tuple[float, float] | None:
    """A grip's optional `slide = [min, max]`: how far (m) the hand may move along the handle (the
    tool frame's x axis) from its `position`, which lies in the range (the hand's place where the
    posture map does not drive the slide)."""
    if not gs.has("slide"):
        return None
    lo, hi = gs.vector("slide", 2, limit=length, unit="m (the tool's length)")
    if not lo < hi:
        raise ConfigError(gs.key("slide"), f"must be [min, max] with min < max, not [{lo:g}, {hi:g}]")
    if not lo <= 0.0 <= hi:
        raise ConfigError(gs.key("slide"), f"[{lo:g}, {hi:g}] must contain 0 (the grip's position, where the "
                                           f"hand is unless the posture map slides it)")
    return float(lo), float(hi)


def _half(rd: TableReader, name: str) -> HalfSpec:
    if not rd.has(name):
        return HalfSpec(None, 0.0, 1.0, "stand", "stand")
    t = rd.table(name)
    lo, hi = t.vector("range", 2)
    if not hi > lo:
        raise ConfigError(t.key("range"), f"must be [min, max] with max > min, not [{lo}, {hi}]")
    poses = t.string_list("poses")
    if len(poses) != 2:
        raise ConfigError(t.key("poses"), "must name two base poses: [at min, at max]")
    spec = HalfSpec(t.string("param"), float(lo), float(hi), poses[0], poses[1])
    t.done()
    return spec


def _provenance(rd: TableReader) -> dict:
    """Optional [provenance.<calibration>]: when, from which source and how well it was made."""
    from datetime import datetime

    p = rd.table("provenance")
    out = {}
    for sect in list(p.data):
        if sect not in PROVENANCE_SECTIONS:
            raise ConfigError(p.key(sect), f"unknown key (calibrations: {', '.join(PROVENANCE_SECTIONS)})")
        t = p.table(sect)
        entry = {"method": t.string("method"), "when": t.string("when"), "source": t.string("source")}
        try:
            datetime.fromisoformat(entry["when"])
        except ValueError:
            raise ConfigError(t.key("when"), f"must be an ISO 8601 date and time, not {entry['when']!r}") from None
        for key in ("residual", "residual_deg"):
            if t.has(key):
                entry[key] = t.number(key, lo=0.0)
        if t.has("samples"):
            n = t.number("samples", lo=0)
            if n != int(n):
                raise ConfigError(t.key("samples"), f"must be a whole number, not {n}")
            entry["samples"] = int(n)
        for key in ("note", "toolpuppet"):
            if t.has(key):
                entry[key] = t.string(key)
        t.done()
        out[sect] = entry
    p.done()
    return out


def _plausible_inputs(blend, skel: Skeleton, tool: ToolShape, ankles, target) -> dict[str, np.ndarray]:
    """Values each blend parameter can take, to check the posture map over at load.

    Every tracked point lies in a box about the feet: within the arms' reach (0.6 stature, the
    body bending and stepping included) plus the tool's length of the feet's midpoint across, and
    from the floor to stature + reach up. `axis` parameters range over the box's projection on
    their axis, `target_distance` from 0 to the farthest corner, `swing_arc` over ±π times its
    radius; 65 values each (17 with two or three inputs, 8 with more: the grid a few thousand
    points, which a learned map's kernel sums over at every load), 0 among them when in range.
    """
    reach = 0.6 * skel.stature + tool.length
    feet = np.array([*np.mean(ankles[:, :2], axis=0), 0.0])
    lo, hi = feet + [-reach, -reach, 0.0], feet + [reach, reach, skel.stature + reach]
    corners = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    n = 65 if len(blend) == 1 else 17 if len(blend) <= 3 else 8
    out = {}
    for b in blend:
        if b.measure == "axis":
            v = (corners - feet - b.origin) @ b.axis
            a, c = float(v.min()), float(v.max())
        elif b.measure == "swing_arc":   # |(T - C)⊥| times an angle in (-pi, pi]
            r = swing_radius(b, np.asarray(target) - feet)
            a, c = -np.pi * r, np.pi * r
        else:
            a, c = 0.0, float(np.max(np.hypot(*(corners[:, :2] - np.asarray(target)[:2]).T)))
        values = np.linspace(a, c, n)
        out[b.name] = np.union1d(values, [0.0]) if a <= 0.0 <= c else values
    return out


def profile_from_dict(data: Mapping, *, base_poses: Mapping | None = None,
                      base_dir: str | Path = ".") -> ToolProfile:
    """Validate a parsed profile table (and the shared base-pose table) into a `ToolProfile`."""
    rd = TableReader(data)
    version = rd.number("schema", lo=1)
    if version > SCHEMA_VERSION:
        raise ConfigError("schema", f"version {int(version)} is newer than this toolpuppet reads ({SCHEMA_VERSION}); upgrade toolpuppet")
    name = rd.string("name")
    description = rd.string("description", "")
    skel = build_skeleton(rd.number("stature", DEFAULT_STATURE, lo=0.5, hi=2.5))

    t = rd.table("tool")
    tool = ToolShape(t.string("kind", choices=TOOL_KINDS), t.number("length", lo=0.01, hi=3.0),
                     t.vector("contact", 3, limit=TOOL_FRAME_LIMIT_M, unit="m"))
    t.done()

    g = rd.table("grip")
    grips = {}
    for side in SIDES:
        if g.has(side):
            gs = g.table(side)
            grips[side] = Grip(gs.vector("position", 3, limit=TOOL_FRAME_LIMIT_M, unit="m"),
                               rpy_quat(gs.vector("rpy_deg", 3, [0, 0, 0], limit=ANGLE_LIMIT_DEG, unit="deg")),
                               _slide(gs, tool.length))
            gs.done()
    g.done()
    if not grips:
        raise ConfigError("grip", "needs at least one of grip.left, grip.right")

    w = rd.table("work")
    work_target = w.vector("target", 3, limit=WORLD_LIMIT_M, unit="m")
    w.done()

    st = rd.table("stance")
    width = st.number("width", 0.175 * skel.stature / 1.75, lo=0.05, hi=1.0)
    stagger = st.number("stagger", 0.0, lo=-0.6, hi=0.6)
    toe_out = np.radians(st.number("toe_out_deg", 0.0, lo=-30, hi=45))
    st.done()
    ankle_h = skel.ankle_height
    # Left foot ahead by half the stagger, right behind; origin at the feet's midpoint.
    ankles = np.array([[stagger / 2, width / 2, ankle_h], [-stagger / 2, -width / 2, ankle_h]])
    foot_yaw = np.array([toe_out, -toe_out])

    b = rd.table("blend")
    blend = []
    for pname in list(b.data):
        bt = b.table(pname)
        point = bt.string("point", choices=POINTS)
        measure = bt.string("measure", "axis", choices=MEASURES)
        axis = bt.vector("axis", 3, [0, 0, 1])
        scale = np.max(np.abs(axis))   # normalised in two steps: |[1e308]*3| overflows
        if measure == "axis" and scale < 1e-9:
            raise ConfigError(bt.key("axis"), "must be a non-zero vector")
        axis = axis / scale if scale > 0 else axis
        if measure == "swing_arc" and scale < 1e-9:
            raise ConfigError(bt.key("axis"), "a swing_arc's axis must be a non-zero vector")
        origin = bt.vector("origin", 3, [0, 0, 0], limit=WORLD_LIMIT_M, unit="m")
        bt.done()
        blend.append(BlendParam(pname, point, measure, axis / max(np.linalg.norm(axis), 1e-12), origin))
    b.done()
    for bp in blend:
        if bp.measure == "swing_arc" and swing_radius(bp, work_target) < 0.05:
            raise ConfigError(f"blend.{bp.name}.origin", "the swing's axis must not pass through the work target")
    if not blend:
        raise ConfigError("blend", "defines no blend parameter")

    c = rd.table("constants", {})
    constants = {k: c.number(k) for k in list(c.data)}
    c.done()

    posture_cfg = rd.raw("posture")
    try:
        posture = posture_map_from_config(posture_cfg, base_dir=base_dir, constants=constants)
    except ConfigError as e:
        key = e.key if (e.key or "").startswith("posture") else ("posture." + e.key if e.key else "posture")
        raise ConfigError(key, e.reason) from None
    names = {p.name for p in blend}
    for inp in posture.inputs:
        if inp not in names:
            raise ConfigError("posture.inputs", f"{inp!r} is not a blend parameter (defined: {', '.join(sorted(names))})")

    posture_weights = weights_from_config(rd.raw("posture_weights", {}))
    stepping = None
    if rd.has("stepping"):
        sp = rd.table("stepping")
        d = SteppingParams()
        stepping = SteppingParams(sp.number("duration", d.duration, lo=0.15, hi=3.0), sp.number("lift", d.lift, lo=0.01, hi=0.3),
                                  sp.number("slack", d.slack, lo=0.0, hi=0.3), sp.number("margin", d.margin, lo=0.0, hi=0.1),
                                  sp.number("max_stride", d.max_stride, lo=0.05, hi=1.2))
        sp.done()
    pivot = None
    if rd.has("pivot"):
        pv = rd.table("pivot")
        d = PivotParams()
        deg = lambda key, v, lo, hi: np.radians(pv.number(key, np.degrees(v), lo=lo, hi=hi))  # noqa: E731
        pivot = PivotParams(deg("free_deg", d.free, 10.0, 90.0), deg("ramp_deg", d.ramp, 1.0, 60.0),
                            deg("heel_lift_deg", d.heel_lift, 0.0, 75.0), deg("heel_rate_deg", d.heel_rate, 1.0, 60.0),
                            deg("roll_deg", d.roll, 0.0, 45.0), pv.number("lead_knee_follows_foot", d.lead_follow, lo=0.0, hi=1.0),
                            pv.number("back_load", d.back_load, lo=0.0, hi=0.5))
        pv.done()
    for side, out in SLIDE_OUTPUTS.items():
        if out in posture.outputs and (side not in grips or grips[side].slide is None):
            raise ConfigError("posture.outputs", f"{out!r} slides the {side} hand, but grip.{side} declares no "
                                                 f"slide = [min, max]")
    upper, lower = _half(rd, "upper"), _half(rd, "lower")
    for key, half in (("upper.param", upper), ("lower.param", lower)):
        if half.param is not None and half.param not in posture.outputs:
            raise ConfigError(key, f"{half.param!r} is not an output of the posture map ({', '.join(posture.outputs)})")

    sm = rd.table("smoothing", {})
    halflife = sm.number("halflife", 0.12, lo=0.0, hi=5.0)
    if 0.0 < halflife < 1e-3:   # the spring's rate 2 ln 2 / halflife overflows near 1e-308
        raise ConfigError(sm.key("halflife"), f"must be 0 (no smoothing) or at least 0.001 s, not {halflife:g}")
    lumbar = sm.number("lumbar_upper_weight", 0.5, lo=0.0, hi=1.0)
    sm.done()

    motions = tuple(rd.string_list("motions", []))
    if rd.has("motions") and not motions:
        raise ConfigError("motions", f"must name at least one built-in motion ({', '.join(MOTIONS)}), "
                                     "or be left out")
    for i, m in enumerate(motions):
        try:
            motion(m)
        except KeyError as e:
            raise ConfigError(f"motions[{i}]", e.args[0]) from None

    # Optional: how an IMU on the tool maps to the tool pose (drivers/pivot.py's pivot model).
    extras = {}
    if rd.has("imu"):
        im = rd.table("imu")
        limits = {"pivot_world": (WORLD_LIMIT_M, "m"), "pivot_in_tool": (TOOL_FRAME_LIMIT_M, "m"),
                  "mount_rpy_deg": (ANGLE_LIMIT_DEG, "deg")}
        imu = {k: im.vector(k, 3, limit=lim, unit=u).tolist() for k, (lim, u) in limits.items() if im.has(k)}
        if im.has("heading_deg"):
            imu["heading_deg"] = im.number("heading_deg", lo=-360.0, hi=360.0)
        im.done()
        extras["imu"] = imu
    if rd.has("avatar"):        # the avatar file this tool is played on (read by the app: app/profiles.py)
        extras["avatar_file"] = rd.string("avatar")
    if rd.has("provenance"):
        extras["provenance"] = _provenance(rd)

    pose_tables = dict(base_poses or {})
    pose_tables.update(rd.table("poses", {}).data)
    poses = {}
    for half, key in ((upper, "upper.poses"), (lower, "lower.poses")):
        for pose_name in (half.pose_min, half.pose_max):
            if pose_name not in pose_tables:
                raise ConfigError(key, f"base pose {pose_name!r} is not defined (known: {', '.join(sorted(pose_tables))})")
            if pose_name not in poses:
                poses[pose_name] = clip_from_config(skel, pose_name, pose_tables[pose_name])
    rd.done()
    check_posture_map(posture, _plausible_inputs(blend, skel, tool, ankles, work_target))

    return ToolProfile(name, description, skel, tool, grips, work_target, ankles, foot_yaw,
                       tuple(blend), constants, posture, upper, lower, poses, halflife, lumbar, motions, extras,
                       posture_weights, stepping, pivot)

