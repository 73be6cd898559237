"""Rig kinematics: a serial chain of prismatic and revolute joints carrying a tool.

A measuring rig (a linear drill rail, a pan/tilt head, a passive measuring arm) is a chain

    T_world_tool(q) = T_base · Π_i [ T_origin_i · M_i(q_i) ] · T_tool

with T_origin_i the fixed transform from the previous joint frame to joint i's frame, and
M_i(q) a rotation by q (rad) about the unit `axis_i` (revolute) or a translation q (m) along it
(prismatic), `axis_i` given in joint i's frame. Poses are (position (…, 3), unit quaternion
(…, 4) x, y, z, w) in the world frame; every function takes a leading batch axis.

The geometric Jacobian J (…, 6, n) maps joint rates to the tool point's linear velocity
(rows 0–2) and the tool's angular velocity (rows 3–5), both in the world frame:

    revolute i:   J_v = a_i × (p_tool − p_i),   J_ω = a_i
    prismatic i:  J_v = a_i,                     J_ω = 0

with a_i the joint axis and p_i the joint frame's origin in the world.

Encoders: joint i is read by one absolute encoder (a CANopen node). Its counts relate to the
joint value by

    q_i = home_i + direction_i · wrap(counts_i − zero_i) / scale_i

scale = resolution (counts per metre) for prismatic joints and resolution / 2π (resolution =
counts per revolution) for revolute ones; wrap(d) = ((d + range/2) mod range) − range/2 with
`range` the encoder's total measuring range (CiA 406 6002h), so a reading that rolls over past 0
still gives the short way round. `zero` is the count read in the home pose (`toolpuppet
calibrate can-zero` records it).

Pure numpy; reading the TOML file is the caller's job (`rig_from_dict` validates a parsed one).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Mapping

import numpy as np

from .config_reader import TableReader, show_value
from .errors import ConfigError
from .rotations import axis_rotation, cross, matrix_to_quat, quat_to_matrix, rotation_log

JOINT_KINDS = ("prismatic", "revolute")
MODES = ("sync", "event")


def rpy_matrix(rpy_deg) -> np.ndarray:
    """URDF fixed-axis roll, pitch, yaw (degrees): R = Rz(yaw) · Ry(pitch) · Rx(roll)."""
    r, p, y = np.radians(np.asarray(rpy_deg, dtype=float))
    return (axis_rotation(np.array([0.0, 0.0, 1.0]), y) @ axis_rotation(np.array([0.0, 1.0, 0.0]), p)
            @ axis_rotation(np.array([1.0, 0.0, 0.0]), r))


@dataclass(frozen=True)
class RigJoint:
    """One joint and the encoder that reads it."""

    name: str
    kind: str                    # "prismatic" | "revolute"
    axis: np.ndarray             # (3,) unit, in the joint frame
    origin: np.ndarray           # (3,) m, joint frame in the previous frame
    origin_rot: np.ndarray       # (3, 3)
    lower: float                 # joint limits, m or rad
    upper: float
    node: int                    # CANopen node id 1..127
    resolution: float            # counts per metre (prismatic) / per revolution (revolute)
    direction: int               # +1 or −1 (CiA 406 6000h bit 0, code sequence)
    zero: int                    # counts read in the home pose
    home: float                  # joint value of the home pose, m or rad
    range: int                   # total measuring range, counts (6002h); wrap modulus

    @property
    def scale(self) -> float:
        """Counts per joint unit (per metre or per radian)."""
        return self.resolution if self.kind == "prismatic" else self.resolution / (2.0 * math.pi)


@dataclass(frozen=True)
class RigBus:
    """How the rig's encoders are read on the bus (the `[can]` table)."""

    mode: str = "sync"           # "sync": TPDOs answer the SYNC (0x080); "event": encoders send on a timer
    sync_hz: float = 100.0       # SYNC rate when the app is the producer (0 = another node produces it)
    pdo_hz: float = 100.0        # event-driven: each encoder's own rate
    heartbeat_ms: float = 100.0  # producer heartbeat period of every node (1017h)
    window_ms: float = 5.0       # event-driven: one joint vector spans at most this much time
    pdo: int = 1                 # which TPDO carries 6004h (1..4: COB-ID 0x180/0x280/0x380/0x480 + node)
    bitrate: int = 500_000


@dataclass(frozen=True)
class Rig:
    name: str
    description: str
    joints: tuple[RigJoint, ...]
    base_pos: np.ndarray         # (3,) world
    base_rot: np.ndarray         # (3, 3)
    tool_pos: np.ndarray         # (3,) tool frame origin in the last joint frame
    tool_rot: np.ndarray         # (3, 3)
    bus: RigBus = field(default_factory=RigBus)
    seed: np.ndarray | None = None   # (n,) IK seed (joint values), default the home pose

    @property
    def n(self) -> int:
        return len(self.joints)

    @property
    def nodes(self) -> tuple[int, ...]:
        return tuple(j.node for j in self.joints)

    @property
    def lower(self) -> np.ndarray:
        return np.array([j.lower for j in self.joints])

    @property
    def upper(self) -> np.ndarray:
        return np.array([j.upper for j in self.joints])

    @property
    def home(self) -> np.ndarray:
        return np.array([j.home for j in self.joints])

    def with_zeros(self, zeros) -> "Rig":
        """The same rig with new encoder zero counts (one per joint)."""
        return replace(self, joints=tuple(replace(j, zero=int(z)) for j, z in zip(self.joints, zeros)))


# --- kinematics ------------------------------------------------------------------------------------
def _chain(rig: Rig, q: np.ndarray):
    """Walk the chain: tool R (…,3,3), p (…,3) and the joints' world axes a (…,n,3), origins (…,n,3)."""
    q = np.asarray(q, dtype=float)
    batch = q.shape[:-1]
    R = np.broadcast_to(rig.base_rot, batch + (3, 3)).copy()
    p = np.broadcast_to(rig.base_pos, batch + (3,)).copy()
    axes = np.empty(batch + (rig.n, 3))
    points = np.empty(batch + (rig.n, 3))
    for i, j in enumerate(rig.joints):
        p = p + R @ j.origin
        R = R @ j.origin_rot
        a = R @ j.axis
        axes[..., i, :] = a
        points[..., i, :] = p
        if j.kind == "revolute":
            R = R @ axis_rotation(j.axis, q[..., i])
        else:
            p = p + a * q[..., i, None]
    p_tool = p + R @ rig.tool_pos
    R_tool = R @ rig.tool_rot
    return R_tool, p_tool, axes, points


def rig_fk_matrix(rig: Rig, q) -> tuple[np.ndarray, np.ndarray]:
    """Tool pose as (position (…,3), rotation (…,3,3)) for joint values q (…, n)."""
    R, p, _, _ = _chain(rig, q)
    return p, R


def rig_fk(rig: Rig, q) -> tuple[np.ndarray, np.ndarray]:
    """Tool pose (position (…,3), quaternion (…,4) x,y,z,w) for joint values q (…, n)."""
    R, p, _, _ = _chain(rig, q)
    return p, matrix_to_quat(R)


def rig_jacobian(rig: Rig, q) -> np.ndarray:
    """Geometric Jacobian (…, 6, n): [J_v; J_ω] of the tool point, world frame (module docstring)."""
    _, p_tool, a, pts = _chain(rig, q)
    J = np.zeros(a.shape[:-2] + (6, rig.n))
    for i, j in enumerate(rig.joints):
        if j.kind == "revolute":
            J[..., 0:3, i] = cross(a[..., i, :], p_tool - pts[..., i, :])
            J[..., 3:6, i] = a[..., i, :]
        else:
            J[..., 0:3, i] = a[..., i, :]
    return J


def pose_error(rig: Rig, q, position, rotation) -> np.ndarray:
    """Task error e (…, 6) = [p_target − p(q); log(R_target · R(q)ᵀ)] (world frame)."""
    p, R = rig_fk_matrix(rig, q)
    e_rot = rotation_log(np.asarray(rotation) @ np.swapaxes(R, -1, -2))
    return np.concatenate([np.asarray(position) - p, e_rot], axis=-1)


def rig_ik(rig: Rig, position, quat, q0=None, *, iters: int = 60, damping: float = 1e-3,
           rot_weight: float = 0.2, tol: float = 1e-16) -> tuple[np.ndarray, np.ndarray]:
    """Joint values reaching tool poses, by damped least squares inside the joint limits.

    Minimises ‖W e(q)‖² with e the task error (`pose_error`) and W = diag(1,1,1, w,w,w) (w =
    `rot_weight`, metres per radian): dq = (JᵀWᵀWJ + λ²I)⁻¹ JᵀWᵀW e, q ← clip(q + dq, limits).
    Batched: every frame iterates at once from `q0` (…, n) (default the rig's seed). A rig with
    fewer than 6 joints gets the least-squares closest pose. Returns (q (…, n), residual (…, 2):
    position error m, rotation error rad).
    """
    position = np.asarray(position, dtype=float)
    target_R = quat_to_matrix(np.asarray(quat, dtype=float))
    batch = position.shape[:-1]
    seed = rig.seed if rig.seed is not None else rig.home
    q = np.broadcast_to(seed if q0 is None else np.asarray(q0, float), batch + (rig.n,)).copy()
    lo, hi = rig.lower, rig.upper
    w = np.array([1.0, 1.0, 1.0, rot_weight, rot_weight, rot_weight])
    lam = damping ** 2 * np.eye(rig.n)
    for _ in range(iters):
        e = pose_error(rig, q, position, target_R) * w
        if float(np.max(np.sum(e * e, axis=-1), initial=0.0)) < tol:
            break
        J = rig_jacobian(rig, q) * w[:, None]
        Jt = np.swapaxes(J, -1, -2)
        dq = np.linalg.solve(Jt @ J + lam, (Jt @ e[..., None]))[..., 0]
        q = np.clip(q + dq, lo, hi)
    e = pose_error(rig, q, position, target_R)
    res = np.stack([np.linalg.norm(e[..., :3], axis=-1), np.linalg.norm(e[..., 3:], axis=-1)], axis=-1)
    return q, res


# --- encoders ---------------------------------------------------------------------------------------
def counts_to_joints(rig: Rig, counts) -> np.ndarray:
    """Joint values (…, n) from encoder counts (…, n) (module docstring for the formula)."""
    c = np.asarray(counts, dtype=np.int64)
    zero = np.array([j.zero for j in rig.joints], dtype=np.int64)
    rng = np.array([j.range for j in rig.joints], dtype=np.int64)
    d = np.mod(c - zero + rng // 2, rng) - rng // 2
    sign = np.array([j.direction for j in rig.joints], dtype=float)
    scale = np.array([j.scale for j in rig.joints])
    return rig.home + sign * d / scale


def joints_to_counts(rig: Rig, q) -> np.ndarray:
    """Encoder counts (…, n) in [0, range) an ideal encoder shows at joint values q (…, n)."""
    q = np.asarray(q, dtype=float)
    zero = np.array([j.zero for j in rig.joints], dtype=np.int64)
    rng = np.array([j.range for j in rig.joints], dtype=np.int64)
    sign = np.array([j.direction for j in rig.joints], dtype=float)
    scale = np.array([j.scale for j in rig.joints])
    d = np.rint(sign * (q - rig.home) * scale).astype(np.int64)
    return np.mod(zero + d, rng)


def within_limits(rig: Rig, q, margin: float = 0.0) -> np.ndarray:
    """True (…) where every joint is inside its limits widened by `margin` of its span."""
    q = np.asarray(q, dtype=float)
    lo, hi = rig.lower, rig.upper
    m = margin * (hi - lo)
    return np.all((q >= lo - m) & (q <= hi + m), axis=-1)


# --- validation of a parsed rig file ------------------------------------------------------------------
def _unit(rd: TableReader, name: str, default=None) -> np.ndarray:
    return rd.direction(name) if default is None else rd.direction(name, default)


def _int(rd: TableReader, name: str, default=None, lo=None, hi=None) -> int:
    v = rd.raw(name) if default is None else rd.raw(name, default)
    if isinstance(v, bool) or not isinstance(v, int):
        raise ConfigError(rd.key(name), f"must be an integer, not {show_value(v)}")
    if (lo is not None and v < lo) or (hi is not None and v > hi):
        raise ConfigError(rd.key(name), f"{show_value(v)} is outside [{lo}, {hi}]")
    return v


def _joint(data, key: str) -> tuple[RigJoint, float]:
    rd = TableReader(data, key)
    name = rd.string("name")
    kind = rd.string("type", choices=JOINT_KINDS)
    axis = _unit(rd, "axis")
    origin = rd.vector("origin", 3, [0.0, 0.0, 0.0])
    origin_rot = rpy_matrix(rd.vector("origin_rpy_deg", 3, [0.0, 0.0, 0.0]))
    if kind == "revolute":
        if rd.has("limits"):
            raise ConfigError(rd.key("limits"), "a revolute joint gives limits_deg, not limits")
        lo, hi = np.radians(rd.vector("limits_deg", 2))
        home = math.radians(rd.number("home_deg", 0.0))
        seed = math.radians(rd.number("ik_seed_deg", math.degrees(home)))
        for k in ("home", "ik_seed"):
            if rd.has(k):
                raise ConfigError(rd.key(k), f"a revolute joint gives {k}_deg (degrees), not {k}")
    else:
        for k in ("limits_deg", "home_deg", "ik_seed_deg"):
            if rd.has(k):
                raise ConfigError(rd.key(k), "a prismatic joint gives limits, home and ik_seed in metres")
        lo, hi = rd.vector("limits", 2)
        home = rd.number("home", 0.0)
        seed = rd.number("ik_seed", home)
    if not hi > lo:
        raise ConfigError(rd.key("limits_deg" if kind == "revolute" else "limits"),
                          f"must be [min, max] with max > min, not [{lo}, {hi}]")
    if not lo <= home <= hi:
        raise ConfigError(rd.key("home_deg" if kind == "revolute" else "home"), "must lie inside the joint limits")
    node = _int(rd, "node", lo=1, hi=127)
    res = rd.number("resolution", lo=1.0)
    direction = _int(rd, "direction", 1)
    if direction not in (1, -1):
        raise ConfigError(rd.key("direction"), f"must be 1 or -1, not {direction}")
    rng = _int(rd, "range", 1 << 32, lo=2, hi=1 << 32)
    zero = _int(rd, "zero", 0, lo=0)
    if zero >= rng:
        raise ConfigError(rd.key("zero"), f"{zero} is outside the encoder's range [0, {rng})")
    j = RigJoint(name, kind, axis, origin, origin_rot, float(lo), float(hi), node, res, direction, zero,
                 float(home), rng)
    span_counts = (hi - lo) * j.scale
    if span_counts >= rng:
        raise ConfigError(rd.key("range"), f"the joint's travel ({span_counts:.0f} counts) does not fit the "
                          f"encoder's range ({rng} counts): readings would be ambiguous")
    rd.done()
    return j, float(seed)


def _bus(rd: TableReader) -> RigBus:
    b = RigBus(
        mode=rd.string("mode", "sync", choices=MODES),
        sync_hz=rd.number("sync_hz", 100.0, lo=0.0, hi=10_000.0),
        pdo_hz=rd.number("pdo_hz", 100.0, lo=0.1, hi=10_000.0),
        heartbeat_ms=rd.number("heartbeat_ms", 100.0, lo=1.0, hi=65_535.0),
        window_ms=rd.number("window_ms", 5.0, lo=0.0, hi=10_000.0),
        pdo=_int(rd, "pdo", 1, lo=1, hi=4),
        bitrate=_int(rd, "bitrate", 500_000, lo=10_000, hi=1_000_000),
    )
    rd.done()
    return b


def rig_from_dict(data: Mapping) -> Rig:
    """Validate a parsed rig description (calibration/rigs/*.toml); errors name the key and reason."""
    rd = TableReader(data)
    _int(rd, "schema", lo=1, hi=1)
    name = rd.string("name")
    description = rd.string("description", "")
    base = rd.table("base", {})
    base_pos = base.vector("position", 3, [0.0, 0.0, 0.0])
    base_rot = rpy_matrix(base.vector("rpy_deg", 3, [0.0, 0.0, 0.0]))
    base.done()
    tool = rd.table("tool", {})
    tool_pos = tool.vector("position", 3, [0.0, 0.0, 0.0])
    tool_rot = rpy_matrix(tool.vector("rpy_deg", 3, [0.0, 0.0, 0.0]))
    tool.done()
    raw_joints = rd.raw("joint")
    if not isinstance(raw_joints, list) or not raw_joints:
        raise ConfigError("joint", "must be a non-empty array of tables ([[joint]] sections)")
    joints = tuple(_joint(j, f"joint[{i}]") for i, j in enumerate(raw_joints))
    seen: dict = {}
    for i, (j, _) in enumerate(joints):
        for attr in ("node", "name"):
            v = getattr(j, attr)
            if (attr, v) in seen:
                raise ConfigError(f"joint[{i}].{attr}", f"{show_value(v)} is used by joint[{seen[(attr, v)]}] too")
            seen[(attr, v)] = i
    bus = _bus(rd.table("can", {}))
    if not isinstance(rd.raw("provenance", {}), dict):       # who wrote the zeros, when (calibrate can-zero)
        raise ConfigError("provenance", "must be a table ([provenance.can_zero])")
    seeds = [j[1] for j in joints]
    joints = tuple(j[0] for j in joints)
    rd.done()
    return Rig(name, description, joints, base_pos, base_rot, tool_pos, tool_rot, bus, np.array(seeds))


# --- one frame, fast: the live decoder's path -------------------------------------------------------
def _mm(a, b):
    """3x3 row-major tuples: a · b."""
    return (a[0] * b[0] + a[1] * b[3] + a[2] * b[6], a[0] * b[1] + a[1] * b[4] + a[2] * b[7],
            a[0] * b[2] + a[1] * b[5] + a[2] * b[8],
            a[3] * b[0] + a[4] * b[3] + a[5] * b[6], a[3] * b[1] + a[4] * b[4] + a[5] * b[7],
            a[3] * b[2] + a[4] * b[5] + a[5] * b[8],
            a[6] * b[0] + a[7] * b[3] + a[8] * b[6], a[6] * b[1] + a[7] * b[4] + a[8] * b[7],
            a[6] * b[2] + a[7] * b[5] + a[8] * b[8])


def _mv(a, v):
    return (a[0] * v[0] + a[1] * v[1] + a[2] * v[2], a[3] * v[0] + a[4] * v[1] + a[5] * v[2],
            a[6] * v[0] + a[7] * v[1] + a[8] * v[2])


class RigKernel:
    """The same maths as `counts_to_joints`, `within_limits` and `rig_fk` for one frame, in plain
    floats: numpy's per-call overhead dominates 3x3 products, and a live decoder turns every SYNC
    into one pose. Tested equal to the batched functions."""

    def __init__(self, rig: Rig) -> None:
        self.rig = rig
        flat = lambda m: tuple(float(x) for x in np.asarray(m).reshape(9))
        self.base = (flat(rig.base_rot), tuple(float(x) for x in rig.base_pos))
        self.joints = []
        for j in rig.joints:
            x, y, z = (float(v) for v in j.axis)
            k = (0.0, -z, y, z, 0.0, -x, -y, x, 0.0)
            kk = _mm(k, k)
            self.joints.append((j.kind == "revolute", flat(j.origin_rot), tuple(float(v) for v in j.origin),
                                (x, y, z), k, kk))
        self.tool = (flat(rig.tool_rot), tuple(float(v) for v in rig.tool_pos))
        self.enc = [(j.zero, j.range, j.range // 2, j.direction / j.scale, j.home) for j in rig.joints]
        self.limits = [(j.lower - LIMIT_MARGIN_DEFAULT * (j.upper - j.lower),
                        j.upper + LIMIT_MARGIN_DEFAULT * (j.upper - j.lower)) for j in rig.joints]

    def counts_to_joints(self, counts) -> list[float]:
        return [home + k * (((c - zero + half) % rng) - half)
                for c, (zero, rng, half, k, home) in zip(counts, self.enc)]

    def within_limits(self, q) -> bool:
        return all(lo <= v <= hi for v, (lo, hi) in zip(q, self.limits))

    def fk(self, q) -> tuple[tuple, tuple]:
        """(position (x, y, z), quaternion (x, y, z, w)) of the tool for joint values q."""
        R, p = self.base
        for (revolute, Ro, o, a, k, kk), v in zip(self.joints, q):
            op = _mv(R, o)
            p = (p[0] + op[0], p[1] + op[1], p[2] + op[2])
            R = _mm(R, Ro)
            if revolute:
                s, c1 = math.sin(v), 1.0 - math.cos(v)
                M = (1.0 + c1 * kk[0], s * k[1] + c1 * kk[1], s * k[2] + c1 * kk[2],
                     s * k[3] + c1 * kk[3], 1.0 + c1 * kk[4], s * k[5] + c1 * kk[5],
                     s * k[6] + c1 * kk[6], s * k[7] + c1 * kk[7], 1.0 + c1 * kk[8])
                R = _mm(R, M)
            else:
                wa = _mv(R, a)
                p = (p[0] + wa[0] * v, p[1] + wa[1] * v, p[2] + wa[2] * v)
        Rt, pt = self.tool
        op = _mv(R, pt)
        p = (p[0] + op[0], p[1] + op[1], p[2] + op[2])
        return p, _quat_of(_mm(R, Rt))


LIMIT_MARGIN_DEFAULT = 0.05


def _quat_of(m) -> tuple:
    """Shepperd's method on a row-major 3x3 tuple; w ≥ 0 (as rotations.matrix_to_quat)."""
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = m
    tr = m00 + m11 + m22
    piv = max(tr, m00, m11, m22)
    if piv == tr:
        q = (m21 - m12, m02 - m20, m10 - m01, 1.0 + tr)
    elif piv == m00:
        q = (1.0 + m00 - m11 - m22, m01 + m10, m02 + m20, m21 - m12)
    elif piv == m11:
        q = (m01 + m10, 1.0 - m00 + m11 - m22, m12 + m21, m02 - m20)
    else:
        q = (m02 + m20, m12 + m21, 1.0 - m00 - m11 + m22, m10 - m01)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if q[3] < 0.0:
        n = -n
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)
