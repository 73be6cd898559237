"""The richer posture vocabulary as parametric joint offsets on top of the blended base poses.

A profile's posture map may drive, besides the `[upper]`/`[lower]` blend parameters, any of the
fixed names (radians and metres; measured the same way on a real actor by core.posture_measure):

- `pelvis_yaw`, `chest_yaw`: headings about Z of the hip line and the shoulder line. The pelvis
  turns by pelvis_yaw; the spine joints share the twist chest_yaw − pelvis_yaw by their weights.
- `forward_bend`, `side_bend`: the trunk's pitch (+ toward the pelvis's +X) and roll (+ toward the
  person's left), shared between the pelvis (hip flexion, hip abduction) and the spine joints.
- `pelvis_shift_x`, `pelvis_shift_y`, `pelvis_drop`: the hip midpoint's travel in the stance frame
  (the weight shift) and how far it is lowered (+ = lower).
- `knee_l`, `knee_r`: knee flexion; where the map gives no `pelvis_drop` the pelvis height is the
  one at which the two legs' mean flexion is this (the feet stay planted, so a knee's flexion is the
  hip's height over its ankle: d = √(a² + b² + 2ab cos κ) for thigh a, shank b).
- `head_follow`: 0..1, the share of the contact point's bearing (seen from the neck, relative to
  the chest's heading) the neck turns the head toward.

Offsets compose as R_pelvis' = R_z(ψ_p) R_x(−σ_p) R_y(β_p) R_pelvis and L_j' = L_j R_y(w_j β_s / k)
R_x(−w_j σ_s / k) R_z(w_j Δψ) per spine joint (its bend turned by the twist below it). The spine's bend weights are scaled so
that, to first order, the pelvis → neck line pitches by β_p + β_s (k = Σ_j w_j c_j, c_j the share of
the pelvis → neck length above joint j). Everything runs on components (floats for the live frame,
(N,) arrays for a batch) from the same formulas.
"""

from __future__ import annotations

import math
from collections.abc import Mapping

import numpy as np

from .errors import ConfigError
from .rotations import FloatOps, c_matmul, c_matvec, c_rot_yxz, c_rot_zxy
from .skeleton import JOINT_RANGES_DEG, Skeleton

VOCABULARY = ("pelvis_yaw", "chest_yaw", "forward_bend", "side_bend", "pelvis_shift_x", "pelvis_shift_y",
              "pelvis_drop", "knee_l", "knee_r", "head_follow")
SPINE = ("spine1", "spine2", "spine3")

# Shares of each name between the pelvis and the spine joints (spine1, spine2, spine3). The twist
# weights are the joints' axial ranges (10, 15, 20 deg) normalised; the pelvis takes part of the
# bends at the hips, as people bend from the hips before the spine.
DEFAULT_WEIGHTS: dict[str, dict[str, float]] = {
    "forward_bend": {"pelvis": 0.5, "spine1": 0.45, "spine2": 0.35, "spine3": 0.2},
    "side_bend": {"pelvis": 0.3, "spine1": 0.4, "spine2": 0.35, "spine3": 0.25},
    "twist": {"spine1": 10 / 45, "spine2": 15 / 45, "spine3": 20 / 45},
}
# Largest trunk twist the spine's axial ranges allow (with a margin); larger requests are clamped.
MAX_TWIST = math.radians(0.95 * sum(JOINT_RANGES_DEG[j][2][1] for j in SPINE))
MAX_HEAD_TURN = math.radians(60.0)
_IDENT = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)


def _wrap(a, xp):
    """Angle wrapped to (−π, π] (floats or arrays)."""
    if xp is FloatOps:
        return (a + math.pi) % (2.0 * math.pi) - math.pi
    return np.mod(a + np.pi, 2.0 * np.pi) - np.pi


def weights_from_config(cfg: Mapping | None, key: str = "posture_weights") -> dict[str, dict[str, float]]:
    """The per-joint shares, the defaults overridden by an optional profile table
    ``[posture_weights.<forward_bend|side_bend|twist>] joint = share``."""
    out = {k: dict(v) for k, v in DEFAULT_WEIGHTS.items()}
    if not isinstance(cfg, Mapping):
        raise ConfigError(key, "must be a table of [posture_weights.<name>] tables")
    for name, table in cfg.items():
        if name not in out:
            raise ConfigError(f"{key}.{name}", f"unknown key (expected {', '.join(out)})")
        if not isinstance(table, Mapping):
            raise ConfigError(f"{key}.{name}", "must be a table of joint = share")
        allowed = set(DEFAULT_WEIGHTS[name])
        for joint, w in table.items():
            if joint not in allowed:
                raise ConfigError(f"{key}.{name}.{joint}", f"unknown joint (expected {', '.join(sorted(allowed))})")
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not 0.0 <= w <= 1.0:
                raise ConfigError(f"{key}.{name}.{joint}", f"must be a number in [0, 1], not {w!r}")
            out[name][joint] = float(w)
        if sum(out[name][j] for j in SPINE) <= 0.0:
            raise ConfigError(f"{key}.{name}", "the spine joints' shares must not all be 0")
    return out


class PostureOffsets:
    """The vocabulary names a posture map drives, applied to a skeleton's blended trunk."""

    def __init__(self, skel: Skeleton, names, weights: Mapping[str, Mapping[str, float]] | None = None,
                 length_scale=(1.0, 1.0, 1.0)) -> None:
        """`length_scale` S = (s_x, s_y, s_z): the map's lengths (shift forward and sideways, drop)
        are for the profile's own body, and `skel` is S times it (core.workspace's scale)."""
        self.names = frozenset(n for n in names if n in VOCABULARY)
        self.k = tuple(float(v) for v in length_scale)
        w = {k: dict(v) for k, v in (weights or DEFAULT_WEIGHTS).items()}
        self.spine = tuple(int(skel.index(j)) for j in SPINE)
        self.neck = int(skel.index("neck"))
        off = skel.offsets
        hips = skel.indices(["l_hip", "r_hip"])
        # c_j: the share of the hip midpoint → neck length (the trunk line measured) that a
        # rotation at spine joint j tilts
        chain = [float(np.linalg.norm(off[skel.index(j)])) for j in ("spine1", "spine2", "spine3", "neck")]
        total = sum(chain) - float(off[hips, 2].mean())
        above = [sum(chain[i + 1:]) / total for i in range(3)]

        def split(name):
            sw = [w[name].get(j, 0.0) for j in SPINE]
            k = sum(s * c for s, c in zip(sw, above))
            return w[name].get("pelvis", 0.0), tuple(s / k for s in sw)
        self._bend = split("forward_bend")
        self._side = split("side_bend")
        tw = [w["twist"].get(j, 0.0) for j in SPINE]
        self._twist = tuple(t / sum(tw) for t in tw)
        # per spine joint (its share of the twist, of the forward bend, of the side bend)
        self._spine_shares = tuple(zip(self._twist, self._bend[1], self._side[1]))
        # the hip midpoint in the pelvis frame (the point the shift and drop place)
        self._hip_mid = tuple(off[hips].mean(axis=0).tolist())
        self.neck_offset = tuple(off[self.neck].tolist())
        self.knee_driven = bool({"knee_l", "knee_r"} & self.names) and "pelvis_drop" not in self.names
        self.rotates = bool({"pelvis_yaw", "chest_yaw", "forward_bend", "side_bend"} & self.names)
        self.moves = bool({"pelvis_shift_x", "pelvis_shift_y", "pelvis_drop"} & self.names)
        self.head = "head_follow" in self.names
        self._chest = "chest_yaw" in self.names

    def __bool__(self) -> bool:
        return bool(self.names)

    def trunk(self, xp, posture: Mapping, root, loc: dict):
        """The pelvis position (3) and rotation (9) for the blended `root` (3) and local rotations
        `loc` {joint: (9)} (the pelvis at 0), with the spine joints' offsets written into `loc`."""
        get = posture.get
        pelvis_r = loc.get(0)
        if self.rotates:
            bend, side = get("forward_bend", 0.0), get("side_bend", 0.0)
            yaw_p = get("pelvis_yaw", 0.0)
            twist = xp.clip(get("chest_yaw", yaw_p) - yaw_p, -MAX_TWIST, MAX_TWIST)
            bp, sp = self._bend[0], self._side[0]
            # R_z(yaw) R_x(side) R_y(bend): the hip line keeps its heading
            turn = c_rot_zxy(xp, yaw_p, -sp * side, bp * bend)
            loc[0] = pelvis_r = turn if pelvis_r is None else c_matmul(turn, pelvis_r)
            bend, side = (1.0 - bp) * bend, (1.0 - sp) * side
            base = [loc.get(j) for j in self.spine]
            spine = self._spine(xp, base, twist, bend, side)
            if self._chest:
                # the twist about bent axes turns the shoulder line a little less or more than asked:
                # one correction step by what the chest's heading misses (slope ~1 in the twist)
                # (the heading atan2(-r01, r11) reads only the y column of r = R_pelvis S1 S2 S3)
                s3 = spine[2]
                y = c_matvec(spine[0], c_matvec(spine[1], (s3[1], s3[4], s3[7])))
                r01 = pelvis_r[0] * y[0] + pelvis_r[1] * y[1] + pelvis_r[2] * y[2]
                r11 = pelvis_r[3] * y[0] + pelvis_r[4] * y[1] + pelvis_r[5] * y[2]
                miss = _wrap(get("chest_yaw") - xp.atan2(-r01, r11), xp)
                spine = self._spine(xp, base, xp.clip(twist + miss, -MAX_TWIST, MAX_TWIST), bend, side)
            for j, m in zip(self.spine, spine):
                loc[j] = m
        elif pelvis_r is None:
            pelvis_r = _IDENT
        if self.moves or self.rotates:
            # place the hip midpoint, not the pelvis joint: R h − h is what the rotation moved it by
            hx, hy, hz = self._hip_mid
            mx, my, mz = c_matvec(pelvis_r, self._hip_mid)
            kx, ky, kz = self.k
            root = (root[0] + kx * get("pelvis_shift_x", 0.0) - (mx - hx), root[1] + ky * get("pelvis_shift_y", 0.0) - (my - hy),
                    root[2] - kz * get("pelvis_drop", 0.0) - (mz - hz))
        return root, pelvis_r

    def _spine(self, xp, base, twist, bend, side):
        """The spine joints' local rotations: each blended one (None: the identity) times its share
        of the twist and the bends. Each joint bends about the pelvis heading frame's axes: its
        frame is turned by the twist T of the joints below it, so its bend (y) and side bend (x)
        are turned by −T."""
        (t1, b1, s1), (t2, b2, s2), (t3, b3, s3) = self._spine_shares
        a1, a2 = t1 * twist, t2 * twist
        # R_y(bend) R_x(side) R_z(twist): bends in the incoming frame
        e1 = c_rot_yxz(xp, b1 * bend, -s1 * side, a1)
        x, y = -s2 * side, b2 * bend
        c, s = xp.cos(a1), xp.sin(a1)
        e2 = c_rot_yxz(xp, c * y - s * x, c * x + s * y, a2)
        x, y = -s3 * side, b3 * bend
        turned = a1 + a2
        c, s = xp.cos(turned), xp.sin(turned)
        e3 = c_rot_yxz(xp, c * y - s * x, c * x + s * y, t3 * twist)
        m1, m2, m3 = base
        return (e1 if m1 is None else c_matmul(m1, e1), e2 if m2 is None else c_matmul(m2, e2),
                e3 if m3 is None else c_matmul(m3, e3))

    def knees(self, posture: Mapping):
        """The knee flexions (left, right) asked for, or None where the pelvis height is not theirs."""
        if not self.knee_driven:
            return None
        kl = posture.get("knee_l", posture.get("knee_r"))
        return kl, posture.get("knee_r", kl)

    def head_turn(self, xp, posture: Mapping, chest_r, chest_p, target, loc: dict) -> None:
        """Turn the neck (local z) by head_follow × the target's bearing from the neck, relative to
        the chest's heading (the x column of its world rotation `chest_r`; `chest_p` its position)."""
        if not self.head:
            return
        nx, ny, _ = c_matvec(chest_r, self.neck_offset)
        dx, dy = target[0] - chest_p[0] - nx, target[1] - chest_p[1] - ny
        bearing = _wrap(xp.atan2(dy, dx) - xp.atan2(chest_r[3], chest_r[0]), xp)
        turn = xp.clip(xp.clip(posture["head_follow"], 0.0, 1.0) * bearing, -MAX_HEAD_TURN, MAX_HEAD_TURN)
        c, s = xp.cos(turn), xp.sin(turn)
        e = (c, -s, 0.0, s, c, 0.0, 0.0, 0.0, 1.0)
        m = loc.get(self.neck)
        loc[self.neck] = e if m is None else c_matmul(m, e)
