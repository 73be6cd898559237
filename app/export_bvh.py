"""BVH export of an animated `BodyPose`.

What the file is, and why (the importer facts it relies on):

* **Axes**: Y up, the character faces +Z, +X is its left (right-handed). Blender's BVH importer
  defaults are `axis_forward='-Z', axis_up='Y'` (bpy.ops.import_anim.bvh; its manual: "its common
  for applications to use Y as the up axis, in that case -Z forward, Y up is needed"), which maps a
  file's +Y to Blender's +Z and its +Z to Blender's −Y — the direction Blender's front view looks
  back from, so the avatar stands upright and faces the front view. MotionBuilder expects a
  Y-up skeleton facing +Z for characterisation.
* **Units**: BVH has no unit. Blender imports with `global_scale=1.0` (1 file unit = 1 Blender
  unit = 1 m), so the default `units="m"` is right-sized there; MotionBuilder works in
  centimetres, so write `units="cm"` for it (`toolpuppet replay … --bvh-units cm`).
* **Rest pose**: a T-pose (retarget.tpose_offsets): zero channels are a T-stance with world-aligned
  joint frames, what MotionBuilder's characterisation wants; the motion itself is unchanged.
* **Channels**: ROOT (the pelvis) `Xposition Yposition Zposition Zrotation Xrotation Yrotation`,
  every JOINT `Zrotation Xrotation Yrotation`: R = Rz(a)·Rx(b)·Ry(c), composed in the listed order
  (the de-facto ZXY; Blender's `rotate_mode='NATIVE'` keeps the file's order). Degrees. Angles are
  unwrapped over time so consecutive frames never jump by 360°.
* **Root**: OFFSET 0 0 0 and absolute position channels, so importers that add the root offset
  and those that do not agree.
* **Frames**: one per animated frame; `Frame Time` = 1 / the session's frame rate.

Numbers are written with fixed `%.6f` formatting, so the same pose gives byte-identical files.
"""

from __future__ import annotations

import io
import os

import numpy as np

from toolpuppet.core.skeleton import Skeleton

from .retarget import GLTF_FROM_WORLD, HumanoidMotion, tpose_corrections, tpose_offsets

UNITS = {"m": 1.0, "cm": 100.0}
BVH_AXES = GLTF_FROM_WORLD          # the same Y-up, +Z-forward, right-handed frame as glTF


def euler_zxy_deg(m: np.ndarray) -> np.ndarray:
    """(a, b, c) degrees (…, 3) with m = Rz(a)·Rx(b)·Ry(c).

    From the product: m[2,1] = sin b, m[0,1] = −sin a cos b, m[1,1] = cos a cos b,
    m[2,0] = −cos b sin c, m[2,2] = cos b cos c. At cos b ≈ 0 (gimbal lock) c is set to 0 and a
    absorbs the rest: a = atan2(m[1,0], m[0,0]).
    """
    m = np.asarray(m, float)
    return np.degrees(_euler_zxy(m[..., 2, 1], m[..., 0, 1], m[..., 1, 1], m[..., 2, 0], m[..., 2, 2],
                                 lambda: (m[..., 1, 0], m[..., 0, 0])))


def _euler_zxy(m21, m01, m11, m20, m22, lock_entries) -> np.ndarray:
    """The ZXY angles (…, 3) in radians from the five entries they need, and (m[1,0], m[0,0]) from
    `lock_entries()`, asked for only where some frame is in gimbal lock."""
    sb = np.clip(m21, -1.0, 1.0)
    out = np.empty(np.shape(sb) + (3,))
    np.arcsin(sb, out=out[..., 1])
    np.arctan2(-m01, m11, out=out[..., 0])
    np.arctan2(-m20, m22, out=out[..., 2])
    lock = np.sqrt(np.maximum(0.0, 1.0 - sb * sb)) < 1e-9
    if lock.any():
        m10, m00 = lock_entries()
        out[..., 0] = np.where(lock, np.arctan2(m10, m00), out[..., 0])
        out[..., 2] = np.where(lock, 0.0, out[..., 2])
    return out


def _hierarchy(names, parents: np.ndarray, offsets: np.ndarray, ends: dict[str, np.ndarray], scale: float,
               axes: np.ndarray = BVH_AXES, default_end: float = 0.0875) -> str:
    """The HIERARCHY section: offsets and end sites turned by `axes` into the file's frame; a leaf
    without an end site gets one `default_end` up our Z."""
    children = _children(parents)
    out = ["HIERARCHY"]

    def vec(v) -> str:
        g = axes @ np.asarray(v, float) * scale
        g = np.where(np.abs(g) < 5e-7, 0.0, g)
        return " ".join(f"{x:.6f}" for x in g)

    def joint(j: int, depth: int) -> None:
        ind = "\t" * depth
        name = names[j]
        if parents[j] < 0:
            out.append(f"{ind}ROOT {name}")
            out.append(f"{ind}{{")
            out.append(f"{ind}\tOFFSET 0.000000 0.000000 0.000000")
            out.append(f"{ind}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation")
        else:
            out.append(f"{ind}JOINT {name}")
            out.append(f"{ind}{{")
            out.append(f"{ind}\tOFFSET {vec(offsets[j])}")
            out.append(f"{ind}\tCHANNELS 3 Zrotation Xrotation Yrotation")
        for c in children[j]:
            joint(c, depth + 1)
        if not children[j]:
            end = ends.get(name, np.array([0.0, 0.0, default_end]))
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET {vec(end)}")
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    joint(int(np.flatnonzero(parents < 0)[0]), 0)
    return "\n".join(out) + "\n"


def _children(parents: np.ndarray) -> dict[int, list[int]]:
    children: dict[int, list[int]] = {j: [] for j in range(len(parents))}
    for j, p in enumerate(parents):
        if p >= 0:
            children[int(p)].append(j)
    return children


def _joint_order(parents: np.ndarray) -> list[int]:
    """Depth-first order of the joints, as the hierarchy declares them (the channels' order)."""
    children = _children(parents)
    order, stack = [], [int(np.flatnonzero(parents < 0)[0])]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    return order


# Entries of a 3×3 rotation (row-major index) the ZXY angles read: m21 m01 m11 m20 m22, then m10 m00.
_EULER_ENTRIES = np.array([7, 1, 4, 6, 8, 3, 0])


def _unwrap_deg(rad: np.ndarray) -> np.ndarray:
    """np.degrees(np.unwrap(np.radians(np.degrees(rad)), axis=0)), computed only on the columns
    that have a step of π or more (np.unwrap leaves the others exactly as they are)."""
    r = np.radians(np.degrees(rad))
    if len(r) > 1:
        step = np.abs(np.diff(r, axis=0)).max(axis=0) >= np.pi
        if step.any():
            cols = np.flatnonzero(step)
            r[:, cols] = np.unwrap(r[:, cols], axis=0)
    return np.degrees(r, out=r)


def motion_channels(skel: Skeleton, positions: np.ndarray, local: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """The MOTION values (N, 6 + 3·(J−1)): root position (file units) and ZXY Euler degrees per joint.

    Per joint j the BVH rotation is A (C_p L_j C_jᵀ) Aᵀ (retarget.tpose_local, then
    convert_rotations to the BVH axes A) = P_j L_j Q_jᵀ with P_j = A C_p, Q_j = A C_j; its entry
    (a, d) is Σ_bc P_ab Q_dc L_bc, so the seven entries the angles need are one (7, 9) matrix
    (rows of kron(P_j, Q_j)) applied to the flattened L_j, joint by joint.
    """
    c = tpose_corrections(skel)
    cp = c[np.where(skel.parents < 0, 0, skel.parents)]
    cp[skel.parents < 0] = np.eye(3)
    return _channels(skel.parents, BVH_AXES @ cp, BVH_AXES @ c, positions[:, _joint_order(skel.parents)[0]] @ BVH_AXES.T,
                     local, scale)


def _channels(parents: np.ndarray, P: np.ndarray, Q: np.ndarray, root: np.ndarray, local: np.ndarray,
              scale: float) -> np.ndarray:
    """motion_channels for any hierarchy: rotations P_j L_j Q_jᵀ (P, Q (J, 3, 3)), the root's
    position `root` (N, 3) already in the file's frame."""
    n, nj = local.shape[0], len(parents)
    order = _joint_order(parents)
    K = np.einsum("jab,jdc->jadbc", P, Q).reshape(nj, 9, 9)[:, _EULER_ENTRIES]   # (J, 7, 9)
    flat = np.asarray(local, float).reshape(n, nj, 9)
    rad = np.empty((n, len(order), 3))
    for k, j in enumerate(order):
        e = flat[:, j] @ K[j, :5].T                                      # (N, 5)
        rad[:, k] = _euler_zxy(e[:, 0], e[:, 1], e[:, 2], e[:, 3], e[:, 4],
                               lambda j=j: (flat[:, j] @ K[j, 5], flat[:, j] @ K[j, 6]))
    eul = _unwrap_deg(rad.reshape(n, -1))                               # continuous over time, same matrices
    out = np.empty((n, 3 + eul.shape[1]))
    out[:, :3] = root * scale
    out[:, 3:] = eul
    return out


def format_fixed(values: np.ndarray, decimals: int = 6, *, block: int = 4096) -> str:
    """Rows of `values` (N, K) as text: each value as Python's ``"%.{decimals}f"``, one space
    between values, ``\n`` after each row — byte for byte what ``fmt % tuple(row)`` gives, built
    with array arithmetic instead of one string operation per number.

    Each value is |x|·10^decimals rounded to an integer whose digits are written as bytes. Where
    that product lies within its rounding error of a half (the only place the float product could
    round differently from Python's exactly rounded decimal), the integer is taken from Python's
    own formatting of that value. Non-finite values, or magnitudes past 2^52 / 10^decimals,
    take the plain per-row path.
    """
    values = np.asarray(values, float)
    n = values.shape[0]
    if values.ndim != 2 or n == 0 or values.shape[1] == 0:
        return "".join(" ".join(f"%.{decimals}f" % x for x in row) + "\n" for row in values.tolist())
    scale = 10.0 ** decimals
    if not np.isfinite(values).all() or np.abs(values).max() * scale >= 2.0 ** 52:
        fmt = " ".join([f"%.{decimals}f"] * values.shape[1]) + "\n"
        return "".join(fmt % tuple(row) for row in values.tolist())
    return "".join(_format_block(values[s:s + block], decimals, scale) for s in range(0, n, block))


def _format_block(x: np.ndarray, decimals: int, scale: float) -> str:
    y = np.abs(x) * scale
    mag = np.rint(y)
    fl = np.floor(y)
    ambiguous = np.abs((y - fl) - 0.5) <= y * 2.0 ** -50            # the product's error bound, ×8
    mag = mag.astype(np.int64)
    if ambiguous.any():
        f = f"%.{decimals}f"
        for i, k in zip(*np.nonzero(ambiguous)):
            mag[i, k] = int((f % x[i, k]).lstrip("-").replace(".", ""))
    ip, fp = np.divmod(mag, np.int64(10 ** decimals))
    nd = np.ones(ip.shape, np.int64)                                   # digits of the integer part
    p = 10
    while p <= ip.max():
        nd += ip >= p
        p *= 10
    d = int(nd.max())
    width = 1 + d + 1 + decimals + 1                                   # sign, digits, '.', decimals, separator
    buf = np.zeros(x.shape + (width,), np.uint8)                       # 0: no byte
    buf[..., 0] = np.where(np.signbit(x), ord("-"), 0)
    q = ip
    for k in range(d):                                                 # integer digits, right to left
        q, r = np.divmod(q, 10)
        col = d - k
        buf[..., col] = np.where(nd > k, r + 48, 0)
    buf[..., 1 + d] = ord(".")
    q = fp
    for k in range(decimals):
        q, r = np.divmod(q, 10)
        buf[..., 1 + d + decimals - k] = r + 48
    buf[..., -1] = ord(" ")
    buf[:, -1, -1] = ord("\n")
    flat = buf.reshape(-1)
    return flat[flat != 0].tobytes().decode("ascii")


def bvh_text(skel: Skeleton, positions: np.ndarray, local: np.ndarray, rate: float, *, units: str = "m") -> str:
    """The whole BVH file as text. `positions` (N, J, 3) world, `local` (N, J, 3, 3), `rate` Hz."""
    scale = _scale(units)
    offsets, ends = tpose_offsets(skel)
    return _file(_hierarchy(skel.names, skel.parents, offsets, ends, scale, default_end=0.05 * skel.stature),
                 motion_channels(skel, positions, local, scale), rate)


def humanoid_bvh_text(motion, rate: float, *, units: str = "m") -> str:
    """A retarget.HumanoidMotion (a loaded avatar's humanoid) as BVH: its bones under the model's
    own names, its rest (the avatar's bind pose, world-aligned frames) as the zero channels, in
    VRM 1.0's frame, which is already BVH's (Y up, facing +Z). A leaf's end site continues its bone
    by half its length."""
    scale = _scale(units)
    eye = np.broadcast_to(np.eye(3), (len(motion.bones), 3, 3))
    leaves = set(range(len(motion.bones))) - set(int(p) for p in motion.parents)
    ends = {motion.names[j]: 0.5 * motion.offsets[j] for j in leaves}
    values = _channels(motion.parents, eye, eye, motion.hips, motion.rotations, scale)
    return _file(_hierarchy(motion.names, motion.parents, motion.offsets, ends, scale, axes=np.eye(3)), values, rate)


def _scale(units: str) -> float:
    if units not in UNITS:
        raise ValueError(f"BVH units must be one of {', '.join(UNITS)}, not {units!r}")
    return UNITS[units]


def _file(hierarchy: str, values: np.ndarray, rate: float) -> str:
    values = np.where(np.abs(values) < 5e-7, 0.0, values)       # no "-0.000000": stable bytes
    buf = io.StringIO()
    buf.write(hierarchy)
    buf.write(f"MOTION\nFrames: {len(values)}\nFrame Time: {1.0 / rate:.8f}\n")
    if len(values):
        buf.write(format_fixed(values, 6))
    return buf.getvalue()


def write_bvh(path: str | os.PathLike, pose, rate: float, *, units: str = "m") -> None:
    """Write `pose` (a core BodyPose, or a retarget.HumanoidMotion) as BVH at `rate` frames per second."""
    if isinstance(pose, HumanoidMotion):
        text = humanoid_bvh_text(pose, rate, units=units)
    else:
        text = bvh_text(pose.skeleton, pose.positions, pose.local_matrices, rate, units=units)
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write(text)
