"""Base-pose clips and the upper/lower-body blend of METHOD.md step S105.

A base pose is data: a clip of one or more frames, each a pelvis offset from the rest position and
a local rotation per joint. For a posture parameter p with extremes p_min (clip A) and p_max
(clip B), r = clamp((p − p_min)/(p_max − p_min), 0, 1) gives the pose between A and B at ratio r
(per-joint slerp, root lerp). Each half of the body is blended by its own parameter, then the
halves are joined with per-joint weights (the lumbar spine shares both).
"""

from __future__ import annotations

import math

from dataclasses import dataclass
from typing import Mapping

import numpy as np

from .config_reader import TableReader
from .errors import ConfigError
from .rotations import (ArrayOps, FloatOps, c_quat_mul, c_quat_slerp, c_quat_to_matrix, quat_conj, quat_from_rotvec,
                        quat_mul, quat_slerp, quat_to_matrix, quat_to_rotvec)
from .skeleton import LOWER_BODY, UPPER_BODY, Skeleton


@dataclass(frozen=True)
class Clip:
    """A base animation: F frames of root offsets (F, 3) and local quaternions (F, J, 4).

    A static pose is a one-frame clip. Multi-frame clips loop at `fps`.
    """

    name: str
    root_offset: np.ndarray
    rotations: np.ndarray
    fps: float = 30.0

    def sample(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Root offsets (N, 3) and local quaternions (N, J, 4) at times t (N,) seconds, looping."""
        t = np.atleast_1d(np.asarray(t, dtype=float))
        f = self.rotations.shape[0]
        if f == 1:
            n = t.shape[0]
            return (np.broadcast_to(self.root_offset[0], (n, 3)),
                    np.broadcast_to(self.rotations[0], (n,) + self.rotations.shape[1:]))
        u = np.mod(t * self.fps, f)
        i0 = np.floor(u).astype(int) % f
        i1 = (i0 + 1) % f
        w = u - np.floor(u)
        root = self.root_offset[i0] * (1 - w[:, None]) + self.root_offset[i1] * w[:, None]
        rots = quat_slerp(self.rotations[i0], self.rotations[i1], np.broadcast_to(w[:, None], i0.shape + (self.rotations.shape[1],)))
        return root, rots


ROOT_OFFSET_LIMIT_M = 2.0
"""Largest offset of a base pose's root (m): beyond it the pose is a typo, not a posture."""


def clip_from_config(skel: Skeleton, name: str, cfg: Mapping) -> Clip:
    """Build a clip from its config table.

    A static pose: ``{rotvec_deg = {joint = [x, y, z], ...}, root_offset = [x, y, z]}``.
    A clip: ``{fps = 30, frames = [<pose>, <pose>, ...]}``. Rotation vectors are in the joint's
    parent frame, in degrees (x: side bend to the right, y: forward bend, z: twist to the left).
    """
    rd = TableReader(cfg, f"poses.{name}")
    if rd.has("frames"):
        frames = rd.raw("frames")
        if not isinstance(frames, list) or not frames:
            raise ConfigError(rd.key("frames"), "must be a non-empty list of poses")
        fps = rd.number("fps", 30.0, lo=0.1, hi=1000.0)
        frame_readers = [TableReader(fr, f"{rd.key('frames')}[{i}]") for i, fr in enumerate(frames)]
        rd.done()
    else:
        fps, frame_readers = 30.0, [rd]
    roots, rots = [], []
    for fr in frame_readers:
        roots.append(fr.vector("root_offset", 3, [0.0, 0.0, 0.0], limit=ROOT_OFFSET_LIMIT_M, unit="m"))
        rv = np.zeros((skel.n_joints, 3))
        joints = fr.table("rotvec_deg", {})
        for joint in list(joints.data):
            if joint not in skel.names:
                raise ConfigError(joints.key(joint), f"unknown joint; joints are {', '.join(skel.names)}")
            rv[skel.index(joint)] = np.radians(joints.vector(joint, 3, limit=720.0, unit="deg"))
        fr.done()
        rots.append(quat_from_rotvec(rv))
    return Clip(name, np.array(roots), np.array(rots), float(fps))


def blend_ratio(p, p_min: float, p_max: float):
    """r = (p − p_min)/(p_max − p_min), clamped to [0, 1] (a float for a float p)."""
    if type(p) is float:
        r = (p - p_min) / (p_max - p_min)
        return 0.0 if r < 0.0 else (1.0 if r > 1.0 else r)
    return np.clip((np.asarray(p, dtype=float) - p_min) / (p_max - p_min), 0.0, 1.0)


class ClipBlend:
    """The pose between clips a (r=0) and b (r=1): root lerp, per-joint slerp.

    For two static poses the slerp is precomputed as a ⊗ exp(r · log(a⁻¹ ⊗ b)), so a frame costs
    a handful of array operations; looping clips are sampled and slerped frame by frame.
    """

    def __init__(self, a: Clip, b: Clip) -> None:
        self.a, self.b = a, b
        self.static = a.rotations.shape[0] == 1 and b.rotations.shape[0] == 1
        if self.static:
            self.qa = a.rotations[0]
            self.log_ab = quat_to_rotvec(quat_mul(quat_conj(self.qa), b.rotations[0]))
            self.root_a = a.root_offset[0]
            self.root_ab = b.root_offset[0] - a.root_offset[0]

    def __call__(self, r: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Root offsets (N, 3) and local quaternions (N, J, 4) at ratios r (N,), times t (N,)."""
        r = np.asarray(r, dtype=float)
        if self.static:
            quats = quat_mul(self.qa, quat_from_rotvec(r[:, None, None] * self.log_ab))
            return self.root_a + r[:, None] * self.root_ab, quats
        ra, qa = self.a.sample(t)
        rb, qb = self.b.sample(t)
        return ra + (rb - ra) * r[:, None], quat_slerp(qa, qb, np.broadcast_to(r[:, None], qa.shape[:2]))


def upper_body_weights(skel: Skeleton, overrides: Mapping[str, float] | None = None) -> np.ndarray:
    """Per-joint weight (J,) of the upper half when the halves are joined.

    Upper-body joints (and everything below them in the tree: arms, head) weigh 1, lower-body
    joints 0, and a joint in both lists (the lumbar spine) 0.5, unless `overrides` says otherwise.
    """
    w = np.zeros(skel.n_joints)
    upper = set(UPPER_BODY)
    for j, name in enumerate(skel.names):
        p = skel.parents[j]
        if name in upper or (p >= 0 and w[p] == 1.0 and name not in LOWER_BODY):
            w[j] = 1.0
    for j, name in enumerate(skel.names):
        if name in upper and name in LOWER_BODY:
            w[j] = 0.5
    for name, value in (overrides or {}).items():
        w[skel.index(name)] = float(np.clip(value, 0.0, 1.0))
    return w


def join_halves(q_lower: np.ndarray, q_upper: np.ndarray, upper_weight: np.ndarray) -> np.ndarray:
    """Trunk pose (N, J, 4) from the two halves: per joint slerp(lower, upper, w_j).

    Joints with w = 0 or 1 are copied; only those that share both halves (the lumbar spine) are
    interpolated.
    """
    out = np.where(upper_weight[:, None] >= 1.0, q_upper, q_lower)
    shared = np.flatnonzero((upper_weight > 0.0) & (upper_weight < 1.0))
    if shared.size:
        out[:, shared] = quat_slerp(q_lower[:, shared], q_upper[:, shared],
                                    np.broadcast_to(upper_weight[shared], (out.shape[0], shared.size)))
    return out


def _first_frame(clip: Clip) -> Clip:
    """The clip's first frame as a static pose."""
    return Clip(clip.name, clip.root_offset[:1], clip.rotations[:1], clip.fps)


class TrunkBlend:
    """Both halves blended by their own ratios and joined (S105) in one pass.

    With static base poses every joint takes its half's precomputed slerp, qa ⊗ exp(r·θ/2 n̂),
    evaluated for all joints in one set of array operations; only the joints shared by both halves
    (0 < w < 1, the lumbar spine) are slerped between the two halves' results. With a looping clip
    the same runs on components too: each clip's neighbouring frames slerped for the time, the
    half's two clips slerped by its ratio, the halves joined per joint (`blend_then_join` is the
    same on arrays).
    """

    def __init__(self, upper: ClipBlend, lower: ClipBlend, upper_weight: np.ndarray) -> None:
        self.upper, self.lower, self.weight = upper, lower, np.asarray(upper_weight, dtype=float)
        self.shared = np.flatnonzero((self.weight > 0.0) & (self.weight < 1.0))
        # Looping clips whose rotations never change on their half's joints (the hammer's
        # breathing lower half moves only its pelvis there) take the static path from their first
        # frames; only the pelvis is sampled.
        self.static = all(np.all(c.rotations[:, half] == c.rotations[:1, half])
                          for half, h in ((self.weight > 0.0, upper), (self.weight < 1.0, lower)) for c in (h.a, h.b))
        if self.static:
            up, lo = (h if h.static else ClipBlend(_first_frame(h.a), _first_frame(h.b)) for h in (upper, lower))
            self.from_upper = self.weight >= 1.0
            # Every joint from its own half, then the shared joints' other half appended.
            pick = self.from_upper[:, None]
            s = self.shared
            self.qa = np.concatenate([np.where(pick, up.qa, lo.qa), up.qa[s]])
            log = np.concatenate([np.where(pick, up.log_ab, lo.log_ab), up.log_ab[s]])
            self.from_upper = np.concatenate([self.from_upper, np.ones(s.size, bool)])
            self.from_upper[s] = False
            self.angle = np.linalg.norm(log, axis=-1)
            self.axis = log / np.where(self.angle > 0.0, self.angle, 1.0)[:, None]
        # The joints whose blended rotation can differ from the identity; every other joint's is
        # exactly the identity. Static halves: per joint (qa, axis, angle) of its own half's
        # qa ⊗ exp(r·θ/2 n̂) as floats, and for a shared joint both halves'.
        j = self.weight.size
        ident = np.array([0.0, 0.0, 0.0, 1.0])

        def moving(clips, joint):
            return any(not np.all(c.rotations[:, joint] == ident) for c in clips)

        halves = (lower.a, lower.b), (upper.a, upper.b)
        self.active: tuple[int, ...] = tuple(
            k for k in range(j)
            if (self.weight[k] < 1.0 and moving(halves[0], k)) or (self.weight[k] > 0.0 and moving(halves[1], k)))
        if self.static:
            def term(i):
                return tuple(self.qa[i].tolist()), tuple(self.axis[i].tolist()), float(self.angle[i])
            shared = {int(s): j + m for m, s in enumerate(self.shared.tolist())}
            self._terms = tuple(
                (k, bool(self.from_upper[k]), term(k), term(shared[k]) if k in shared else None, float(self.weight[k]))
                for k in self.active)
        self._root = (tuple(lower.root_a.tolist()), tuple(lower.root_ab.tolist())) if lower.static else None
        self._root_terms = None if lower.static or not self.static else _HalfTerms(lower, (), root=True)
        if self.static:
            # `local_matrices` of a joint from one half only: (k, from upper, θ, R_a, R_a [n̂]×,
            # R_a [n̂]×²) with R_a, the products as row-major 9-tuples, flattened
            self._rodrigues = []
            for k, up, (qa, n, angle), other, _ in self._terms:
                if other is None:
                    ra = quat_to_matrix(np.array(qa))
                    nx = np.array([[0.0, -n[2], n[1]], [n[2], 0.0, -n[0]], [-n[1], n[0], 0.0]])
                    self._rodrigues.append((k, up, angle, tuple(np.concatenate(
                        [ra.ravel(), (ra @ nx).ravel(), (ra @ nx @ nx).ravel()]).tolist())))
        if not self.static:
            lo = {k for k in self.active if self.weight[k] < 1.0}
            up = {k for k in self.active if self.weight[k] > 0.0}
            self._halves = (_HalfTerms(lower, sorted(lo), root=True), _HalfTerms(upper, sorted(up)))
            self._joins = tuple((k, float(self.weight[k])) for k in self.active)

    def components(self, xp, r_upper, r_lower, t=None):
        """Both halves on components (floats for one frame, arrays (N,) for a batch): pelvis
        offset (3) and {joint: quaternion (4)} of the `active` joints (every other joint is the
        identity). Static halves: per joint qa ⊗ (n̂ sin(r θ/2), cos(r θ/2)) from its half; a shared
        joint's other half likewise (the upper's), then slerp(lower, upper, w). With a looping clip
        (times t needed: a float or (N,)) each half's clips are sampled at t (slerp between the
        neighbouring frames, as `Clip.sample`) and slerped by the half's ratio (`ClipBlend`), then
        joined as `join_halves`; the same figures as `__call__`'s array path to rounding.
        """
        if not self.static:
            return self._clip_components(xp, r_upper, r_lower, t)
        quats = {}
        sin, cos = xp.sin, xp.cos
        for k, up, (qa, (nx, ny, nz), angle), other, w in self._terms:
            if other is not None:
                quats[k] = self._shared(xp, up, qa, (nx, ny, nz), angle, other, w, r_upper, r_lower)
                continue
            half = 0.5 * (r_upper if up else r_lower) * angle
            sh = sin(half)
            quats[k] = c_quat_mul(qa, (nx * sh, ny * sh, nz * sh, cos(half)))
        return self._root_offset(xp, r_lower, t), quats

    def local_matrices(self, xp, r_upper, r_lower, t=None):
        """`components` with the rotations as matrices (row-major 9-tuples). A static joint of one
        half is R_a exp(α [n̂]×) = R_a + sin α (R_a [n̂]×) + (1 − cos α)(R_a [n̂]×²), α = r θ
        (Rodrigues; the products precomputed), the same rotation as its quaternion qa ⊗ exp(α/2 n̂);
        a joint shared by both halves, and looping clips, go through their quaternions."""
        if not self.static:
            root, quats = self._clip_components(xp, r_upper, r_lower, t)
            return root, {k: c_quat_to_matrix(*q) for k, q in quats.items()}
        mats = {}
        sin, cos = xp.sin, xp.cos
        for k, up, angle, (a0, a1, a2, a3, a4, a5, a6, a7, a8, p0, p1, p2, p3, p4, p5, p6, p7, p8,
                           q0, q1, q2, q3, q4, q5, q6, q7, q8) in self._rodrigues:
            a = (r_upper if up else r_lower) * angle
            s, v = sin(a), 1.0 - cos(a)
            mats[k] = (a0 + s * p0 + v * q0, a1 + s * p1 + v * q1, a2 + s * p2 + v * q2,
                       a3 + s * p3 + v * q3, a4 + s * p4 + v * q4, a5 + s * p5 + v * q5,
                       a6 + s * p6 + v * q6, a7 + s * p7 + v * q7, a8 + s * p8 + v * q8)
        for k, up, (qa, (nx, ny, nz), angle), other, w in self._terms:
            if other is not None:
                mats[k] = c_quat_to_matrix(*self._shared(xp, up, qa, (nx, ny, nz), angle, other, w, r_upper, r_lower))
        return self._root_offset(xp, r_lower, t), mats

    def _root_offset(self, xp, r_lower, t):
        """The pelvis offset of the static path: the lower half's lerp, or its looping clips'
        sampled at t."""
        if self._root_terms is not None:
            return self._root_terms(xp, r_lower, t)[1]
        (ax, ay, az), (bx, by, bz) = self._root
        return (ax + r_lower * bx, ay + r_lower * by, az + r_lower * bz)

    @staticmethod
    def _shared(xp, up, qa, n, angle, other, w, r_upper, r_lower):
        """A static joint of both halves: its own half's qa ⊗ exp(r θ/2 n̂), the other half's
        likewise, slerped by the joint's upper-body weight w."""
        sin, cos = xp.sin, xp.cos
        half = 0.5 * (r_upper if up else r_lower) * angle
        sh = sin(half)
        q = c_quat_mul(qa, (n[0] * sh, n[1] * sh, n[2] * sh, cos(half)))
        qb, (mx, my, mz), angle = other
        half = 0.5 * r_upper * angle
        sh = sin(half)
        return c_quat_slerp(xp, q, c_quat_mul(qb, (mx * sh, my * sh, mz * sh, cos(half))), w)

    def _clip_components(self, xp, r_upper, r_lower, t):
        """`components` with a looping clip in either half."""
        lo_q, root = self._halves[0](xp, r_lower, t)
        up_q, _ = self._halves[1](xp, r_upper, t)
        quats = {}
        for k, w in self._joins:
            if w >= 1.0:
                quats[k] = up_q[k]
            elif w > 0.0:
                quats[k] = c_quat_slerp(xp, lo_q[k], up_q[k], w)
            else:
                quats[k] = lo_q[k]
        return root, quats

    def blend_then_join(self, r_upper: np.ndarray, r_lower: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The general array path: sample both clips of each half, slerp, `join_halves`.
        Pelvis offsets (N, 3) and local quaternions (N, J, 4)."""
        _, q_upper = self.upper(r_upper, t)
        root, q_lower = self.lower(r_lower, t)
        return root, join_halves(q_lower, q_upper, self.weight)

    def __call__(self, r_upper: np.ndarray, r_lower: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pelvis offsets (N, 3) and local quaternions (N, J, 4)."""
        r_upper, r_lower = np.asarray(r_upper, dtype=float), np.asarray(r_lower, dtype=float)
        n = np.broadcast_shapes(r_upper.shape, r_lower.shape)[0]
        root, active = self.components(ArrayOps, r_upper, r_lower, np.broadcast_to(np.asarray(t, dtype=float), (n,)))
        quats = np.zeros((n, self.weight.size, 4))
        quats[..., 3] = 1.0
        for k, q in active.items():
            quats[:, k] = np.stack(np.broadcast_arrays(*q), axis=-1)
        return np.stack(np.broadcast_arrays(*root), axis=-1), quats


class _HalfTerms:
    """One half's ClipBlend on components for the joints `joints` (and its pelvis offset).

    Static: per joint qa ⊗ exp(r log(qa⁻¹ qb)) and root_a + r (root_b − root_a), as `ClipBlend`.
    Otherwise each clip is sampled at t as `Clip.sample` (`_ClipTerms`) and the two are slerped
    (roots lerped) by r.
    """

    def __init__(self, blend: ClipBlend, joints, root: bool = False) -> None:
        self.static = blend.static
        self.joints = tuple(int(k) for k in joints)
        self.with_root = root
        if self.static:
            log = blend.log_ab[list(self.joints)] if self.joints else np.zeros((0, 3))
            ang = np.linalg.norm(log, axis=-1)
            axis = log / np.where(ang > 0.0, ang, 1.0)[:, None]
            self._terms = tuple((k, tuple(blend.qa[k].tolist()), tuple(axis[m].tolist()), float(ang[m]))
                                for m, k in enumerate(self.joints))
            self._root = (tuple(blend.root_a.tolist()), tuple(blend.root_ab.tolist()))
        else:
            self._clips = (_ClipTerms(blend.a, self.joints), _ClipTerms(blend.b, self.joints))

    def __call__(self, xp, r, t):
        """({joint: quaternion (4)}, pelvis offset (3) or None) at ratio r, time t."""
        out = {}
        if self.static:
            sin, cos = xp.sin, xp.cos
            for k, qa, (nx, ny, nz), angle in self._terms:
                half = 0.5 * r * angle
                sh = sin(half)
                out[k] = c_quat_mul(qa, (nx * sh, ny * sh, nz * sh, cos(half)))
            if not self.with_root:
                return out, None
            (ax, ay, az), (bx, by, bz) = self._root
            return out, (ax + r * bx, ay + r * by, az + r * bz)
        (qa, ra), (qb, rb) = (c(t, self.with_root) for c in self._clips)
        for k in self.joints:
            out[k] = c_quat_slerp(xp, qa[k], qb[k], r)
        if not self.with_root:
            return out, None
        (ax, ay, az), (bx, by, bz) = ra, rb
        return out, (ax + (bx - ax) * r, ay + (by - ay) * r, az + (bz - az) * r)


class _ClipTerms:
    """`Clip.sample` on components for some joints: floats for a float t, arrays (N,) for t (N,).

    u = t·fps mod F, frames i0 = ⌊u⌋ mod F and i1 = i0 + 1 mod F, weight w = u − ⌊u⌋: per joint
    slerp(q[i0], q[i1], w), root lerp. A joint that is the same in every frame is that constant.
    """

    def __init__(self, clip: Clip, joints) -> None:
        self.f, self.fps = clip.rotations.shape[0], float(clip.fps)
        rot = clip.rotations
        self.const = {k: tuple(rot[0, k].tolist()) for k in joints if np.all(rot[:, k] == rot[0, k])}
        self.moving = tuple(k for k in joints if k not in self.const)
        self.root_const = tuple(clip.root_offset[0].tolist()) if np.all(clip.root_offset == clip.root_offset[0]) else None
        # floats: per frame the moving joints' quaternions and the root; arrays: a (components, F) table
        self._frames = tuple(tuple(tuple(rot[f, k].tolist()) for k in self.moving) for f in range(self.f))
        self._roots = tuple(tuple(r) for r in clip.root_offset.tolist())
        self._table = np.ascontiguousarray(np.concatenate([rot[:, list(self.moving)].reshape(self.f, -1),
                                                           clip.root_offset], axis=1).T)

    def __call__(self, t, with_root: bool):
        """({joint: quaternion (4)} of the joints, root offset (3) or None) at time t."""
        root = self.root_const if with_root else None
        need_root = with_root and root is None
        if not self.moving and not need_root:
            return self.const, root
        f = self.f
        if type(t) is float:
            u = (t * self.fps) % f
            fl = math.floor(u)
            i0 = fl % f
            i1, w = (i0 + 1) % f, u - fl
            f0, f1 = self._frames[i0], self._frames[i1]
            qs = {k: c_quat_slerp(FloatOps, f0[m], f1[m], w) for m, k in enumerate(self.moving)}
            if need_root:
                r0, r1 = self._roots[i0], self._roots[i1]
                root = (r0[0] * (1 - w) + r1[0] * w, r0[1] * (1 - w) + r1[1] * w, r0[2] * (1 - w) + r1[2] * w)
        else:
            u = np.mod(t * self.fps, f)
            fl = np.floor(u)
            i0 = fl.astype(int) % f
            i1, w = (i0 + 1) % f, u - fl
            g0, g1 = self._table[:, i0], self._table[:, i1]
            qs = {k: c_quat_slerp(ArrayOps, tuple(g0[4 * m:4 * m + 4]), tuple(g1[4 * m:4 * m + 4]), w)
                  for m, k in enumerate(self.moving)}
            if need_root:
                o, v = 4 * len(self.moving), 1 - w
                root = (g0[o] * v + g1[o] * w, g0[o + 1] * v + g1[o + 1] * w, g0[o + 2] * v + g1[o + 2] * w)
        if self.const:
            qs.update(self.const)
        return qs, root


def critically_damped(targets: np.ndarray, dt: np.ndarray, halflife: float,
                      x0: np.ndarray | None = None, v0: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Critically damped spring following `targets` (N, K) frame by frame.

    Exact integration of x'' = −2y x' − y² (x − g) over each step with y = 2 ln2 / halflife
    (Holden, "Spring-It-On", 2021). Returns the smoothed values (N, K) and the final state (x, v)
    to carry into the next call. A jump in the target therefore never snaps the trunk. Each step
    is the affine map of `spring_step`, (x, v) ← M (x, v) + c g with
    M = e [[1 + y h, h], [−y² h, 1 − y h]], c = (1 − e (1 + y h), e y² h), e = e^(−y h); a short
    batch runs it on Python floats, a long one composes the maps by a doubling (Hillis–Steele)
    prefix scan in ⌈log₂ N⌉ array passes (the same figures to rounding).
    """
    targets = np.asarray(targets, dtype=float)
    n, k = targets.shape
    dt = np.broadcast_to(np.asarray(dt, dtype=float), (n,))
    if halflife <= 0.0:
        return targets.copy(), targets[-1].copy(), np.zeros(k)
    y = 2.0 * math.log(2.0) / halflife
    xs = (targets[0] if x0 is None else np.asarray(x0, dtype=float)).tolist()
    vs = [0.0] * k if v0 is None else np.asarray(v0, dtype=float).tolist()
    if n >= _SCAN_MIN:
        return _spring_scan(targets, dt, y, np.array(xs), np.array(vs))
    out = np.empty_like(targets)
    rows = targets.tolist()
    for i, (g, h) in enumerate(zip(rows, dt.tolist())):
        spring_step(xs, vs, g, h, y)
        out[i] = xs
    return out, np.array(xs), np.array(vs)


_SCAN_MIN = 256  # from this many frames `critically_damped` composes its steps by a prefix scan


def _spring_scan(targets, dt, y, x0, v0):
    """`critically_damped` for a long batch: inclusive prefix scan of the steps' affine maps
    (A, b) ∘ (A', b') = (A A', A b' + b) on components, then (x, v)_i = A_i (x0, v0) + b_i."""
    e = np.exp(-y * dt)
    yh = y * dt
    a00, a01, a10, a11 = e * (1.0 + yh), e * dt, -e * y * yh, e * (1.0 - yh)
    b0, b1 = (1.0 - a00)[:, None] * targets, (e * y * yh)[:, None] * targets
    n, s = dt.shape[0], 1
    while s < n:
        p00, p01, p10, p11 = a00[:-s], a01[:-s], a10[:-s], a11[:-s]
        q00, q01, q10, q11 = a00[s:], a01[s:], a10[s:], a11[s:]
        c0, c1 = b0[:-s], b1[:-s]
        b0[s:], b1[s:] = q00[:, None] * c0 + q01[:, None] * c1 + b0[s:], q10[:, None] * c0 + q11[:, None] * c1 + b1[s:]
        a00[s:], a01[s:], a10[s:], a11[s:] = (q00 * p00 + q01 * p10, q00 * p01 + q01 * p11,
                                              q10 * p00 + q11 * p10, q10 * p01 + q11 * p11)
        s *= 2
    x = a00[:, None] * x0 + a01[:, None] * v0 + b0
    v_last = a10[-1] * x0 + a11[-1] * v0 + b1[-1]
    return x, x[-1].copy(), v_last


def spring_step(xs: list, vs: list, goal, h: float, y: float) -> None:
    """One exact step of `critically_damped` over dt = h on float lists, in place:
    j0 = x − g, j1 = v + y j0, x ← e^(−y h)(j0 + j1 h) + g, v ← e^(−y h)(v − j1 y h)."""
    e = math.exp(-y * h)
    for c in range(len(xs)):
        g = goal[c]
        j0 = xs[c] - g
        j1 = vs[c] + j0 * y
        xs[c] = e * (j0 + j1 * h) + g
        vs[c] = e * (vs[c] - j1 * y * h)
