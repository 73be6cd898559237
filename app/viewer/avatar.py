"""The avatar as drawable primitives: tapered capsules and ellipsoids placed from a BodyPose.

A mannequin: ellipsoid pelvis, belly, chest and head (with hair and a nose, so its facing reads),
capsule limbs tapering toward the extremities, shoes, and hands built per tool from its `Grasp`:
a palm pad beside the handle and three-segment fingers plus a thumb curled around it, defined in
the hand frame (origin at the grip point, +z toward the wrist), so the hand closes on the handle
wherever the arm puts it.

`AvatarBuilder(profile).build(pose, i)` → `Primitives` of frame i: capsules (K, 11) =
a (3), r_a, b (3), r_b, colour (3); ellipsoids (E, 15) = centre (3), three semi-axis vectors (9),
colour (3); a kind per primitive (body, hand, finger). Everything is in the world frame (metres).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolpuppet.core.rotations import quat_to_matrix

from .geometry import srgb
from .tools import GRASPS, Grasp

SKIN = "#e0ac8a"
SHIRT = "#3f6fb0"
TROUSERS = "#394049"
SHOES = "#2a211c"
HAIR = "#3b2a20"
SIDE = {"left": "l_", "right": "r_"}


@dataclass
class Primitives:
    capsules: np.ndarray        # (K, 11)
    ellipsoids: np.ndarray      # (E, 15)
    capsule_kind: np.ndarray    # (K,) 0 body, 1 back of the hand, 2 finger (or thumb)
    ellipsoid_kind: np.ndarray  # (E,)

    def shadow_capsules(self) -> np.ndarray:
        """The floor's shadow casters as capsules (a, r_a, b, r_b): the limbs, and every ellipsoid
        as a capsule along its major axis (the palms stand for the hands: a finger's shade at hand
        height is under 2 %)."""
        caps = self.capsules[self.capsule_kind == 0, :8]
        e = self.ellipsoids
        ax = e[:, 3:12].reshape(-1, 3, 3)
        ln = np.linalg.norm(ax, axis=-1)
        k = np.argmax(ln, axis=-1)
        major = ax[np.arange(len(e)), k]
        r = np.sort(ln, axis=-1)[:, 1]
        half = np.maximum(np.max(ln, axis=-1) - r, 0.0)[:, None] * major / np.max(ln, axis=-1, keepdims=True)
        ell = np.hstack([e[:, :3] - half, r[:, None], e[:, :3] + half, r[:, None]])
        return np.vstack([caps, ell])


def _frame(d: np.ndarray, u: np.ndarray, side: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    d = d / np.linalg.norm(d)
    u = u - np.dot(u, d) * d
    u = u / np.linalg.norm(u)
    b = np.cross(u, d) if side == "right" else np.cross(d, u)
    return d, u, b


def hand_shape(grasp: Grasp, side: str, grip_pos: np.ndarray, grip_quat: np.ndarray):
    """Capsules (K, 8: a, r_a, b, r_b) and the palm ellipsoid (centre (3), axes (3, 3) as columns) of a
    hand holding the tool with `grasp`, in the hand frame (origin at the grip point, +z to the wrist)."""
    p_g = np.asarray(grip_pos, float)
    r_g = quat_to_matrix(np.asarray(grip_quat, float))
    axis = np.asarray(grasp.axis, float)
    axis = axis / np.linalg.norm(axis)
    point = np.asarray(grasp.point, float)
    caps: list[tuple] = []
    if grasp.style == "wrap":
        c = point + np.dot(p_g - point, axis) * axis        # axis point nearest the grip
        off = p_g - c
        if grasp.palm is not None:
            u0 = np.asarray(grasp.palm, float)
        elif np.linalg.norm(off) > 0.008:
            u0 = off
        else:
            u0 = np.array([0.0, -1.0 if side == "right" else 1.0, 0.0])
        d, u, b = _frame(axis, u0, side)
        R = grasp.radius

        def at(phi_deg, s, rho):
            ph = np.radians(phi_deg)
            return c + d * s + rho * (np.cos(ph) * u + np.sin(ph) * b)

        fingers = [(0.030, 0.0095), (0.010, 0.0098), (-0.010, 0.0093), (-0.028, 0.0083)]
        for k, (s, rf) in enumerate(fingers):
            phis = [-20.0, -95.0, -168.0, -232.0 + 6 * k]
            rho = R + rf * 1.02
            pts = [at(phi, s + 0.002 * j * (1 if k < 2 else -1), rho - 0.0012 * j) for j, phi in enumerate(phis)]
            radii = [rf * 1.08, rf, rf * 0.93, rf * 0.85]
            for j in range(3):
                caps.append((pts[j], radii[j], pts[j + 1], radii[j + 1]))
        thumb = [at(60.0, -0.040, R + 0.017), at(100.0, -0.012, R + 0.0135), at(140.0, 0.012, R + 0.0125),
                 at(172.0, 0.026, R + 0.0115)]
        tr = [0.0135, 0.0115, 0.0105, 0.0095]
        for j in range(3):
            caps.append((thumb[j], tr[j], thumb[j + 1], tr[j + 1]))
        palm_c = at(8.0, 0.002, R + 0.0135)
        palm_u = np.cos(np.radians(8.0)) * u + np.sin(np.radians(8.0)) * b
        palm_b = np.cross(d, palm_u)
        palm_axes = np.stack([d * 0.047, palm_u * 0.0145, palm_b * 0.036], axis=-1)
    else:  # flat palm on a surface with normal `axis` (pointing away from the hand), fingers up (+z)
        n = axis
        up = np.array([0.0, 0.0, 1.0]) - np.dot([0.0, 0.0, 1.0], n) * n
        up /= np.linalg.norm(up)
        w = np.cross(n, up) * (1.0 if side == "right" else -1.0)      # toward the thumb
        palm_c = p_g + n * 0.005
        palm_axes = np.stack([n * 0.013, w * 0.042, up * 0.048], axis=-1)
        for k, y in enumerate([0.027, 0.009, -0.009, -0.026]):
            rf = [0.0092, 0.0095, 0.0091, 0.0082][k]
            length = [0.078, 0.085, 0.08, 0.066][k]
            base = palm_c + w * y + up * 0.038 + n * 0.004
            mid = base + up * length * 0.55 + n * 0.002
            tip = base + up * length + n * 0.004
            caps += [(base, rf, mid, rf * 0.95), (mid, rf * 0.95, tip, rf * 0.82)]
        t0 = palm_c + w * 0.032 - up * 0.012
        t1 = t0 + w * 0.03 + up * 0.022 + n * 0.002
        t2 = t1 + w * 0.022 + up * 0.028 + n * 0.004
        caps += [(t0, 0.013, t1, 0.011), (t1, 0.011, t2, 0.0095)]
    # Tool frame → hand frame: x_h = R_gᵀ (x_t − p_g).
    to_hand = lambda x: r_g.T @ (np.asarray(x, float) - p_g)
    out = np.array([[*to_hand(a), ra, *to_hand(bb), rb] for a, ra, bb, rb in caps])
    return out, to_hand(palm_c), r_g.T @ palm_axes


class AvatarBuilder:
    """Places the mannequin's primitives for one tool profile's skeleton and grips."""

    def __init__(self, profile, *, colors: dict | None = None) -> None:
        skel = profile.skeleton
        self.skel = skel
        self.hands = tuple(profile.hands)
        H = skel.stature / 1.75
        col = {"skin": SKIN, "shirt": SHIRT, "trousers": TROUSERS, "shoes": SHOES, "hair": HAIR}
        col.update(colors or {})
        c = {k: srgb(v) for k, v in col.items()}
        ix = skel.index
        # Joint-to-joint capsules: (joint a, joint b, r_a, r_b, colour).
        limb = [("neck", "head", 0.052, 0.047, "skin")]
        for s in ("l_", "r_"):
            limb += [(s + "clavicle", s + "shoulder", 0.058, 0.055, "shirt"),
                     (s + "shoulder", s + "elbow", 0.050, 0.040, "shirt"),
                     (s + "elbow", s + "wrist", 0.038, 0.027, "skin"),
                     (s + "hip", s + "knee", 0.082, 0.056, "trousers"),
                     (s + "knee", s + "ankle", 0.055, 0.040, "trousers")]
        self._ja = np.array([ix(a) for a, *_ in limb])
        self._jb = np.array([ix(b) for _, b, *_ in limb])
        self._limb_r = np.array([[ra, rb] for _, _, ra, rb, _ in limb]) * H
        self._limb_c = np.array([c[k] for *_, k in limb])
        # Ellipsoids on joints: (joint, centre offset in the joint frame, semi-axes in it, colour).
        ell = [("pelvis", (0.0, 0.0, 0.0), (0.105, 0.165, 0.11), "trousers"),
               ("spine1", (0.0, 0.0, 0.035), (0.1, 0.15, 0.075), "trousers"),
               ("spine2", (0.0, 0.0, 0.01), (0.098, 0.148, 0.13), "shirt"),
               ("spine3", (-0.008, 0.0, 0.06), (0.102, 0.18, 0.15), "shirt"),
               ("head", (0.012, 0.0, 0.098), (0.098, 0.082, 0.118), "skin"),
               ("head", (-0.012, 0.0, 0.128), (0.095, 0.085, 0.102), "hair"),
               ("head", (0.098, 0.0, 0.085), (0.018, 0.012, 0.024), "skin"),
               ("l_ankle", (0.055, 0.0, -0.045), (0.13, 0.05, 0.042), "shoes"),
               ("r_ankle", (0.055, 0.0, -0.045), (0.13, 0.05, 0.042), "shoes")]
        self._ej = np.array([ix(j) for j, *_ in ell])
        self._eoff = np.array([o for _, o, _, _ in ell]) * H
        self._esemi = np.array([s for _, _, s, _ in ell]) * H
        self._ec = np.array([c[k] for *_, k in ell])
        # Hands: capsules and palm in the hand frame, per side held; drawn as the fingers of both
        # hands, then each hand's back (wrist to palm), then the palms.
        grasps = GRASPS.get(profile.tool.kind, GRASPS["hammer"])
        fingers, finger_joint, palm_c, palm_ax = [], [], [], []
        for side in ("left", "right"):
            hand = ix(SIDE[side] + "hand")
            if side in profile.grips:
                g = profile.grips[side]
                caps, pc, pax = hand_shape(grasps[side], side, g.position, g.rotation)
            else:   # a free hand: a relaxed fist under the wrist
                caps = np.array([[0.0, 0.0, 0.0, 0.022, 0.0, 0.0, -0.03, 0.02]])
                pc, pax = np.array([0.0, 0.0, 0.0]), np.diag([0.022, 0.04, 0.045])
            fingers.append(caps)
            finger_joint += [hand] * len(caps)
            palm_c.append(pc)
            palm_ax.append(pax)
        self._fingers, self._finger_joint = np.vstack(fingers), np.array(finger_joint)
        self._hand_joint = np.array([ix(SIDE[s] + "hand") for s in ("left", "right")])
        self._wrist_joint = np.array([ix(SIDE[s] + "wrist") for s in ("left", "right")])
        self._palm_c, self._palm_ax = np.array(palm_c), np.array(palm_ax)
        self.skin = c["skin"]
        nl, nf = len(self._ja), len(self._fingers)
        self._capsule_kind = np.concatenate([np.zeros(nl, np.int8), np.full(nf, 2, np.int8), np.ones(2, np.int8)])
        self._ellipsoid_kind = np.concatenate([np.zeros(len(self._ej), np.int8), np.ones(2, np.int8)])

    def build(self, pose, i: int = -1) -> Primitives:
        P = pose.positions[i]
        M = pose.world_matrices[i]
        nl, nf, ne = len(self._ja), len(self._fingers), len(self._ej)
        caps = np.empty((nl + nf + 2, 11))
        caps[:nl, 0:3], caps[:nl, 4:7] = P[self._ja], P[self._jb]
        caps[:nl, 3], caps[:nl, 7] = self._limb_r[:, 0], self._limb_r[:, 1]
        caps[:nl, 8:11] = self._limb_c
        Pf, Mf, fl = P[self._finger_joint], M[self._finger_joint], self._fingers
        caps[nl:nl + nf, 0:3] = Pf + np.einsum("kij,kj->ki", Mf, fl[:, 0:3])
        caps[nl:nl + nf, 4:7] = Pf + np.einsum("kij,kj->ki", Mf, fl[:, 4:7])
        caps[nl:nl + nf, 3], caps[nl:nl + nf, 7] = fl[:, 3], fl[:, 7]
        Mh = M[self._hand_joint]
        palm = P[self._hand_joint] + np.einsum("kij,kj->ki", Mh, self._palm_c)
        caps[nl + nf:, 0:3], caps[nl + nf:, 3] = P[self._wrist_joint], 0.026
        caps[nl + nf:, 4:7], caps[nl + nf:, 7] = palm, 0.024
        caps[nl:, 8:11] = self.skin
        ells = np.empty((ne + 2, 15))
        ells[:ne, 0:3] = P[self._ej] + np.einsum("eij,ej->ei", M[self._ej], self._eoff)
        axes = M[self._ej] * self._esemi[:, None, :]                 # columns scaled: semi-axis vectors
        ells[:ne, 3:12] = axes.transpose(0, 2, 1).reshape(-1, 9)
        ells[:ne, 12:15] = self._ec
        ells[ne:, 0:3] = palm
        ells[ne:, 3:12] = (Mh @ self._palm_ax).transpose(0, 2, 1).reshape(-1, 9)
        ells[ne:, 12:15] = self.skin
        return Primitives(caps, ells, self._capsule_kind, self._ellipsoid_kind)

    def bones(self, pose, i: int = -1) -> np.ndarray:
        """The skeleton as thin capsules (K, 8) joint → parent, and joints as balls."""
        P = pose.positions[i]
        par = self.skel.parents
        child = np.flatnonzero(par >= 0)
        bones = np.hstack([P[par[child]], np.full((len(child), 1), 0.007), P[child], np.full((len(child), 1), 0.007)])
        balls = np.hstack([P, np.full((len(P), 1), 0.016), P, np.full((len(P), 1), 0.016)])
        return np.vstack([bones, balls])
