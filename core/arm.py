"""The 7-DoF human arm (S-R-W: spherical shoulder, revolute elbow, spherical wrist).

Model (right arm, shoulder frame trunk-aligned: X forward, Y left, Z up, origin at the shoulder joint
centre; at q = 0 the arm hangs along -Z and every joint frame has the shoulder frame's orientation):

    j  name                axis (moving frame)   limits (deg)   then
    1  shoulder_flexion    (0, -1, 0)            [-60, 170]
    2  shoulder_abduction  (-1, 0, 0)            [-30, 150]
    3  shoulder_rotation   (0, 0, 1)             [-90, 90]      translate (0, 0, -upper)
    4  elbow_flexion       (0, -1, 0)            [0, 150]       translate (0, 0, -fore)
    5  wrist_pronation     (0, 0, 1)             [-85, 85]
    6  wrist_flexion       (1, 0, 0)             [-70, 80]
    7  wrist_deviation     (0, -1, 0)            [-30, 20]      hand tip at (0, 0, -hand)

    R_hand = R1 R2 R3 R4 R5 R6 R7,  R_i = exp([a_i]x q_i)
    tip    = R1R2R3 (0,0,-upper) + R1..R4 (0,0,-fore) + R1..R7 (0,0,-hand)

The left arm is the mirror image across the XZ plane, M = diag(1, -1, 1): axes a -> (-a_x, a_y, -a_z),
same limits. Because M R(a, q) M = R(-(M a), q), the left chain at q is M (right chain at q) M: a
mirrored target gives the same joint angles.

Everything is batched over a leading axis N. numpy only.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .rotations import axes_rotations

JOINT_NAMES = (
    "shoulder_flexion",
    "shoulder_abduction",
    "shoulder_rotation",
    "elbow_flexion",
    "wrist_pronation",
    "wrist_flexion",
    "wrist_deviation",
)

RIGHT_AXES = np.array(
    [
        [0.0, -1.0, 0.0],
        [-1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
        [0.0, -1.0, 0.0],
        [0.0, 0.0, 1.0],
        [1.0, 0.0, 0.0],
        [0.0, -1.0, 0.0],
    ]
)
LIMITS_DEG = np.array(
    [[-60.0, 170.0], [-30.0, 150.0], [-90.0, 90.0], [0.0, 150.0], [-85.0, 85.0], [-70.0, 80.0], [-30.0, 20.0]]
)
MIRROR = np.array([1.0, -1.0, 1.0])  # the XZ-plane reflection M = diag(1, -1, 1)


@dataclass(frozen=True, eq=False)
class ArmChain:
    """One arm: side ('right' or 'left'), segment lengths upper_len/fore_len/hand_len (m), joint axes
    (7, 3) in the moving frames, joint limits lower/upper (7,) rad."""

    side: str
    upper_len: float
    fore_len: float
    hand_len: float
    axes: np.ndarray = field(repr=False)
    lower: np.ndarray = field(repr=False)
    upper: np.ndarray = field(repr=False)

    @property
    def reach(self) -> float:
        """Shoulder-to-tip distance of the straight arm (m)."""
        return self.upper_len + self.fore_len + self.hand_len

    @property
    def mirror(self) -> bool:
        """True for the left arm (solved as the mirror image of the right)."""
        return self.side == "left"


def arm_chain(side: str = "right", upper: float = 0.30, fore: float = 0.27, hand: float = 0.08) -> ArmChain:
    """Build the arm chain for `side`; the left axes are the right ones mirrored, a -> (-a_x, a_y, -a_z)."""
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', not {side!r}")
    if min(upper, fore, hand) <= 0.0:
        raise ValueError("segment lengths must be positive")
    axes = RIGHT_AXES.copy()
    if side == "left":
        axes = axes * np.array([-1.0, 1.0, -1.0])
    axes = axes + 0.0  # no negative zeros
    lim = np.radians(LIMITS_DEG)
    for a in (axes, lim):
        a.setflags(write=False)
    lo, hi = lim[:, 0].copy(), lim[:, 1].copy()
    lo.setflags(write=False)
    hi.setflags(write=False)
    return ArmChain(side, float(upper), float(fore), float(hand), axes, lo, hi)


@dataclass(frozen=True, eq=False)
class ArmFK:
    """Forward kinematics of a batch.

    points   (N, 4, 3): shoulder, elbow, wrist, tip positions in the shoulder frame.
    tip_rot  (N, 3, 3): hand frame (after joint 7) in the shoulder frame.
    frames   (N, 7, 3, 3): F_i = R_1 ... R_i, the frame after joint i.
    origins  (N, 7, 3): position of joint i's centre.
    joint_axes (N, 7, 3): joint i's axis in the shoulder frame, F_i a_i.
    """

    points: np.ndarray
    tip_rot: np.ndarray
    frames: np.ndarray
    origins: np.ndarray
    joint_axes: np.ndarray


def _as_q(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape[-1] != 7:
        raise ValueError(f"q must end in 7 joint angles, got shape {q.shape}")
    return q.reshape(-1, 7)


def arm_fk(chain: ArmChain, q: np.ndarray) -> ArmFK:
    """Forward kinematics: F_i = F_{i-1} R_i; elbow = F_3 (0,0,-upper); wrist = elbow + F_4 (0,0,-fore);
    tip = wrist + F_7 (0,0,-hand). q (N, 7) or (7,) -> batch of N."""
    q = _as_q(q)
    n = q.shape[0]
    frames = axes_rotations(chain.axes, q)         # R_i, then in place their running products F_i
    for i in range(1, 7):
        np.matmul(frames[:, i - 1], frames[:, i], out=frames[:, i])
    shoulder = np.zeros((n, 3))
    elbow = -chain.upper_len * frames[:, 2, :, 2]
    wrist = elbow - chain.fore_len * frames[:, 3, :, 2]
    tip = wrist - chain.hand_len * frames[:, 6, :, 2]
    points = np.stack([shoulder, elbow, wrist, tip], axis=1)
    origins = np.stack([shoulder, shoulder, shoulder, elbow, wrist, wrist, wrist], axis=1)
    joint_axes = np.einsum("nkij,kj->nki", frames, chain.axes)
    return ArmFK(points, frames[:, 6].copy(), frames, origins, joint_axes)


def arm_jacobian(chain: ArmChain, q: np.ndarray) -> np.ndarray:
    """Geometric Jacobian (N, 6, 7) of the hand tip in the shoulder frame, linear rows first:
    J_v[:, i] = z_i x (p_tip - o_i), J_w[:, i] = z_i, with z_i the world axis of joint i."""
    fk = arm_fk(chain, q)
    z = fk.joint_axes
    lever = fk.points[:, 3][:, None, :] - fk.origins
    jv = np.cross(z, lever)
    return np.concatenate([np.swapaxes(jv, 1, 2), np.swapaxes(z, 1, 2)], axis=1)


def manipulability(j: np.ndarray) -> np.ndarray:
    """Yoshikawa's manipulability w = sqrt(det(J J^T)) (0 at a singularity); J (..., m, n)."""
    j = np.asarray(j, dtype=float)
    jjt = j @ np.swapaxes(j, -1, -2)
    return np.sqrt(np.maximum(np.linalg.det(jjt), 0.0))


def sr_inverse(j: np.ndarray, lam) -> np.ndarray:
    """Singularity-robust inverse (Nakamura & Hanafusa 1986): J* = J^T (J J^T + lam I)^-1.

    J (..., m, n); lam a scalar or an array over the batch (...). Returns (..., n, m). Computed as
    ((J J^T + lam I)^-1 J)^T, the matrix being symmetric."""
    j = np.asarray(j, dtype=float)
    m = j.shape[-2]
    lam = np.asarray(lam, dtype=float)[..., None, None]
    a = j @ np.swapaxes(j, -1, -2) + lam * np.eye(m)
    return np.swapaxes(np.linalg.solve(a, j), -1, -2)


def segment_rotations(chain: ArmChain, q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local rotations the skeleton needs: shoulder R1 R2 R3, elbow R4, wrist R5 R6 R7 (each (N, 3, 3))."""
    r = axes_rotations(chain.axes, _as_q(q))
    return r[:, 0] @ r[:, 1] @ r[:, 2], r[:, 3], r[:, 4] @ r[:, 5] @ r[:, 6]


def _fmt(x: float) -> str:
    s = f"{x:g}"
    return "0" if s == "-0" else s


_INERTIAL = (
    '    <inertial><origin xyz="0 0 0"/><mass value="0.1"/><inertia ixx="1e-4" ixy="0" ixz="0" '
    'iyy="1e-4" iyz="0" izz="1e-4"/></inertial>\n'
)


def arm_urdf(chain: ArmChain) -> str:
    """URDF text of the chain, structured as shared/bench/arm7.urdf: links torso, link_<joint>..., hand_tip;
    seven revolute joints (origins: elbow at (0,0,-upper), wrist_pronation at (0,0,-fore)), a fixed
    hand_tip_joint at (0,0,-hand)."""
    links = ["torso"] + [f"link_{name}" for name in JOINT_NAMES] + ["hand_tip"]
    out = ['<?xml version="1.0"?>\n', "<!-- generated by toolpuppet.core.arm.arm_urdf; do not edit -->\n"]
    out.append(f'<robot name="arm7{"" if chain.side == "right" else "_left"}">\n')
    for link in links:
        out.append(f'  <link name="{link}">\n{_INERTIAL}  </link>\n')
    offsets = [0.0, 0.0, 0.0, -chain.upper_len, -chain.fore_len, 0.0, 0.0]
    for i, name in enumerate(JOINT_NAMES):
        ax = " ".join(_fmt(float(v)) for v in chain.axes[i])
        out.append(
            f'  <joint name="{name}" type="revolute">\n'
            f'    <parent link="{links[i]}"/><child link="{links[i + 1]}"/>\n'
            f'    <origin xyz="0 0 {_fmt(offsets[i])}" rpy="0 0 0"/>\n'
            f'    <axis xyz="{ax}"/>\n'
            f'    <limit lower="{chain.lower[i]:.10f}" upper="{chain.upper[i]:.10f}" effort="100" velocity="20"/>\n'
            "  </joint>\n"
        )
    out.append(
        '  <joint name="hand_tip_joint" type="fixed">\n'
        f'    <parent link="{links[7]}"/><child link="hand_tip"/>\n'
        f'    <origin xyz="0 0 {_fmt(-chain.hand_len)}" rpy="0 0 0"/>\n'
        "  </joint>\n"
    )
    out.append("</robot>\n")
    return "".join(out)
