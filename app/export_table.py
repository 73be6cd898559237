"""CSV and NPZ export of an animated session, for analysis.

CSV: a header row, then one row per frame:
``t, valid, tool_x, tool_y, tool_z, tool_qx, tool_qy, tool_qz, tool_qw``, the blend parameters by
name, the posture parameters by name, and ``<joint>_x, <joint>_y, <joint>_z`` for every joint. `t`
is seconds from the session's start; poses are in the world frame of ARCHITECTURE.md (metres, Z
up, X forward, Y left; quaternions x y z w). A posture parameter whose name equals a blend
parameter's is written as ``posture_<name>`` so no two columns share a name.

NPZ: the same data as arrays (`t`, `valid`, `tool_pos`, `tool_quat`, `positions` (N, J, 3),
`rotations` (N, J, 4) world quaternions, `joint_names`, `parents`, `blend_<name>`,
`posture_<name>`), written without pickle (plain dtypes) and with fixed zip timestamps, so the same
pose gives byte-identical files.
"""

from __future__ import annotations

import io
import os
import zipfile

import numpy as np


def columns(pose) -> list[str]:
    """The CSV header, in order."""
    blend, posture = list(pose.blend), list(pose.posture)
    cols = ["t", "valid", "tool_x", "tool_y", "tool_z", "tool_qx", "tool_qy", "tool_qz", "tool_qw"]
    cols += blend
    cols += [f"posture_{k}" if k in blend or k in cols[:9] else k for k in posture]
    for name in pose.skeleton.names:
        cols += [f"{name}_x", f"{name}_y", f"{name}_z"]
    return cols


def table(pose, t: np.ndarray) -> np.ndarray:
    """(N, len(columns)) float values in the column order."""
    n = len(pose)
    parts = [np.asarray(t, float)[:, None], np.asarray(pose.valid, float)[:, None], pose.tool_pos, pose.tool_quat]
    parts += [np.broadcast_to(np.asarray(v, float), (n,))[:, None] for v in pose.blend.values()]
    parts += [np.broadcast_to(np.asarray(v, float), (n,))[:, None] for v in pose.posture.values()]
    parts.append(pose.positions.reshape(n, -1))
    return np.concatenate(parts, axis=1)


def write_csv(path: str | os.PathLike, pose, t: np.ndarray) -> None:
    cols = columns(pose)
    values = table(pose, t)
    fmt = ",".join(["%.6f", "%d"] + ["%.9g"] * (len(cols) - 2)) + "\n"
    with open(path, "w", encoding="ascii", newline="\n") as f:
        f.write(",".join(cols) + "\n")
        f.write("".join(fmt % (row[0], int(row[1]), *row[2:]) for row in values.tolist()))


def npz_arrays(pose, t: np.ndarray) -> dict[str, np.ndarray]:
    skel = pose.skeleton
    out = {
        "t": np.asarray(t, float), "valid": np.asarray(pose.valid, bool),
        "tool_pos": pose.tool_pos, "tool_quat": pose.tool_quat,
        "positions": pose.positions, "rotations": pose.rotations,
        "joint_names": np.array(skel.names, dtype="U32"), "parents": np.asarray(skel.parents, np.int64),
    }
    for k, v in pose.blend.items():
        out[f"blend_{k}"] = np.broadcast_to(np.asarray(v, float), (len(pose),)).copy()
    for k, v in pose.posture.items():
        out[f"posture_{k}"] = np.broadcast_to(np.asarray(v, float), (len(pose),)).copy()
    return out


def write_npz(path: str | os.PathLike, pose, t: np.ndarray) -> None:
    """Like np.savez, but with a fixed timestamp on every member (np.savez stamps the wall clock)."""
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as z:
        for name, arr in npz_arrays(pose, t).items():
            buf = io.BytesIO()
            np.lib.format.write_array(buf, np.ascontiguousarray(arr), allow_pickle=False)
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            info.external_attr = 0o644 << 16
            z.writestr(info, buf.getvalue())
