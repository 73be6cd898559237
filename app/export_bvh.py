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

from .retarget import GLTF_FROM_WORLD, convert_rotations, tpose_local, tpose_offsets

UNITS = {"m": 1.0, "cm": 100.0}
BVH_AXES = GLTF_FROM_WORLD          # the same Y-up, +Z-forward, right-handed frame as glTF


def euler_zxy_deg(m: np.ndarray) -> np.ndarray:
    """(a, b, c) degrees (…, 3) with m = Rz(a)·Rx(b)·Ry(c).

    From the product: m[2,1] = sin b, m[0,1] = −sin a cos b, m[1,1] = cos a cos b,
    m[2,0] = −cos b sin c, m[2,2] = cos b cos c. At cos b ≈ 0 (gimbal lock) c is set to 0 and a
    absorbs the rest: a = atan2(m[1,0], m[0,0]).
    """
    sb = np.clip(m[..., 2, 1], -1.0, 1.0)
    b = np.arcsin(sb)
    cb = np.sqrt(np.maximum(0.0, 1.0 - sb * sb))
    lock = cb < 1e-9
    a = np.where(lock, np.arctan2(m[..., 1, 0], m[..., 0, 0]), np.arctan2(-m[..., 0, 1], m[..., 1, 1]))
    c = np.where(lock, 0.0, np.arctan2(-m[..., 2, 0], m[..., 2, 2]))
    return np.degrees(np.stack([a, b, c], axis=-1))


def _hierarchy(skel: Skeleton, offsets: np.ndarray, ends: dict[str, np.ndarray], scale: float) -> str:
    children: dict[int, list[int]] = {j: [] for j in range(skel.n_joints)}
    for j, p in enumerate(skel.parents):
        if p >= 0:
            children[int(p)].append(j)
    out = ["HIERARCHY"]

    def vec(v) -> str:
        g = BVH_AXES @ np.asarray(v, float) * scale
        g = np.where(np.abs(g) < 5e-7, 0.0, g)
        return " ".join(f"{x:.6f}" for x in g)

    def joint(j: int, depth: int) -> None:
        ind = "\t" * depth
        name = skel.names[j]
        if skel.parents[j] < 0:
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
            end = ends.get(name, np.array([0.0, 0.0, 0.05 * skel.stature]))
            out.append(f"{ind}\tEnd Site")
            out.append(f"{ind}\t{{")
            out.append(f"{ind}\t\tOFFSET {vec(end)}")
            out.append(f"{ind}\t}}")
        out.append(f"{ind}}}")

    joint(int(np.flatnonzero(skel.parents < 0)[0]), 0)
    return "\n".join(out) + "\n"


def _joint_order(skel: Skeleton) -> list[int]:
    """Depth-first order of the joints, as the hierarchy declares them (the channels' order)."""
    children: dict[int, list[int]] = {j: [] for j in range(skel.n_joints)}
    for j, p in enumerate(skel.parents):
        if p >= 0:
            children[int(p)].append(j)
    order, stack = [], [int(np.flatnonzero(skel.parents < 0)[0])]
    while stack:
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children[j]))
    return order


def motion_channels(skel: Skeleton, positions: np.ndarray, local: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """The MOTION values (N, 6 + 3·(J−1)): root position (file units) and ZXY Euler degrees per joint."""
    lt = convert_rotations(tpose_local(skel, local), BVH_AXES)
    eul = euler_zxy_deg(lt)                                     # (N, J, 3)
    eul = np.degrees(np.unwrap(np.radians(eul), axis=0))        # continuous over time, same matrices
    order = _joint_order(skel)
    root = order[0]
    pos = positions[:, root] @ BVH_AXES.T * scale
    return np.concatenate([pos, eul[:, order].reshape(len(eul), -1)], axis=1)


def bvh_text(skel: Skeleton, positions: np.ndarray, local: np.ndarray, rate: float, *, units: str = "m") -> str:
    """The whole BVH file as text. `positions` (N, J, 3) world, `local` (N, J, 3, 3), `rate` Hz."""
    if units not in UNITS:
        raise ValueError(f"BVH units must be one of {', '.join(UNITS)}, not {units!r}")
    scale = UNITS[units]
    offsets, ends = tpose_offsets(skel)
    values = motion_channels(skel, positions, local, scale)
    values = np.where(np.abs(values) < 5e-7, 0.0, values)       # no "-0.000000": stable bytes
    buf = io.StringIO()
    buf.write(_hierarchy(skel, offsets, ends, scale))
    buf.write(f"MOTION\nFrames: {len(values)}\nFrame Time: {1.0 / rate:.8f}\n")
    if len(values):
        fmt = " ".join(["%.6f"] * values.shape[1]) + "\n"
        buf.write("".join(fmt % tuple(row) for row in values.tolist()))
    return buf.getvalue()


def write_bvh(path: str | os.PathLike, pose, rate: float, *, units: str = "m") -> None:
    """Write `pose` (a core BodyPose) as BVH at `rate` frames per second."""
    text = bvh_text(pose.skeleton, pose.positions, pose.local_matrices, rate, units=units)
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write(text)
