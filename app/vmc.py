"""VMC protocol sender: the avatar's pose as OSC over UDP (protocol.vmc.info, Performer → Marionette).

    sender = VmcSender("127.0.0.1", 39539)      # a UDP client: it sends, it never listens
    sender.send_frame(pose, i, t)               # one bundle per frame
    sender.close()

Each frame is one OSC bundle:
  /VMC/Ext/Root/Pos  "root"  0 0 0  0 0 0 1          (the avatar root at the origin)
  /VMC/Ext/Bone/Pos  <HumanBodyBones name>  p.x p.y p.z  q.x q.y q.z q.w   for every humanoid bone
  /VMC/Ext/T  <seconds>       /VMC/Ext/OK 1
Bone values are *local* poses (as the reference sender sends `Transform.localPosition/
localRotation`) in Unity's left-handed frame (Y up, Z forward, X right; metres), against the
model's rest with world-aligned bone frames (VRM's normalised humanoid, retarget.HumanoidMotion:
the T-pose for ours, a loaded avatar's own bind pose for it, so a receiver that loaded the same
model puts its hands on the tool): `Hips` carries the hips' world position, every other bone its
rest offset from its parent. Bone names are Unity's `HumanBodyBones` names (VRM's, capitalised;
VRM 1.0's thumb metacarpal/proximal are Unity's proximal/intermediate). OSC floats are float32.
"""

from __future__ import annotations

import socket

import numpy as np

from toolpuppet.core.errors import ToolpuppetError
from toolpuppet.core.rotations import matrix_to_quat

from .retarget import UNITY_FROM_VRM, HumanoidMotion, convert_rotations, pose_motion

DEFAULT_HOST, DEFAULT_PORT = "127.0.0.1", 39539


def parse_hostport(text: str) -> tuple[str, int]:
    """"HOST:PORT", "HOST" or ":PORT" → (host, port), defaults 127.0.0.1:39539."""
    host, sep, port = (text or "").rpartition(":")
    if not sep:
        host, port = text, ""
    host = host.strip("[]") or DEFAULT_HOST
    try:
        p = int(port) if port else DEFAULT_PORT
    except ValueError:
        raise ToolpuppetError(f"--vmc {text!r}: the port must be a number (HOST:PORT, e.g. 127.0.0.1:39539)") from None
    if not 0 < p < 65536:
        raise ToolpuppetError(f"--vmc {text!r}: port {p} is outside 1–65535")
    return host, p


def vmc_bones(motion) -> tuple[list[str], np.ndarray, np.ndarray]:
    """Unity bone names, local positions (N, B, 3) and local quaternions (N, B, 4), Unity frame, of a
    retarget.HumanoidMotion (or a BodyPose on our skeleton): R_u = D R D, p_u = D p with
    D = UNITY_FROM_VRM (Unity's x is the character's right)."""
    if not isinstance(motion, HumanoidMotion):
        motion = pose_motion(motion)
    d = UNITY_FROM_VRM
    q = matrix_to_quat(convert_rotations(motion.rotations, d))
    pos = np.broadcast_to(motion.offsets @ d.T, (len(motion), len(motion.bones), 3)).copy()
    pos[:, 0] = motion.hips @ d.T
    return [unity_bone_name(b) for b in motion.bones], pos, q


def unity_bone_name(vrm_bone: str) -> str:
    """Unity's HumanBodyBones name of a VRM 1.0 bone: "leftUpperArm" → "LeftUpperArm"."""
    for vrm, unity in (("ThumbMetacarpal", "ThumbProximal"), ("ThumbProximal", "ThumbIntermediate")):
        if vrm_bone.endswith(vrm):
            vrm_bone = vrm_bone[: -len(vrm)] + unity
            break
    return vrm_bone[:1].upper() + vrm_bone[1:]


def connected_udp_socket(host: str, port: int) -> socket.socket:
    """A UDP socket connected to host:port, so the kernel binds it to the address of the
    interface whose route reaches the target (127.0.0.1 for a local receiver), not to 0.0.0.0,
    where an unconnected sender's first datagram would bind it: reachable on every interface."""
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
    except socket.gaierror as e:
        raise ToolpuppetError(f"--vmc {host}:{port}: cannot resolve {host!r} ({e.strerror})") from None
    last = None
    for family, kind, proto, _name, addr in infos:
        sock = socket.socket(family, kind, proto)
        try:
            sock.connect(addr)
            return sock
        except OSError as e:
            sock.close()
            last = e
    raise ToolpuppetError(f"--vmc {host}:{port}: no route to it ({last.strerror if last else 'no address'})")


class VmcSender:
    """Sends frames of a BodyPose over VMC (OSC/UDP; python-osc builds the bundles); a client only,
    on a socket bound to the interface that reaches the target (`local_address`). With `avatar` (a
    loaded app/avatars Avatar the pose is solved on) it sends that avatar's own humanoid bones
    (avatar_motion), so a receiver that loaded the same model shows its hands on the tool."""

    def __init__(self, host: str = DEFAULT_HOST, port: int = DEFAULT_PORT, *, avatar=None) -> None:
        try:
            import pythonosc  # noqa: F401  (the bundles are built with it)
        except ImportError:
            raise ToolpuppetError("VMC streaming needs python-osc: pip install 'python-osc>=1.8'") from None
        self.host, self.port = host, port
        self.sock = connected_udp_socket(host, port)
        self.local_address = self.sock.getsockname()[:2]
        self.sent = 0
        self.avatar = avatar
        self._cache = None

    def send_frame(self, pose, i: int, t: float) -> None:
        """Frame `i` of `pose` (a BodyPose or a HumanoidMotion) as one bundle (Root, every bone, T, OK)."""
        if self._cache is None or self._cache[0] is not pose:
            if self.avatar is not None and not isinstance(pose, HumanoidMotion):
                from .avatar_motion import avatar_motion
                self._cache = (pose, *vmc_bones(avatar_motion(self.avatar, pose)))
            else:
                self._cache = (pose, *vmc_bones(pose))
        _, names, pos, q = self._cache
        self.send_values(names, pos[i], q[i], t)

    def send_values(self, names, pos: np.ndarray, q: np.ndarray, t: float) -> None:
        from pythonosc.osc_bundle_builder import IMMEDIATELY, OscBundleBuilder
        from pythonosc.osc_message_builder import OscMessageBuilder

        b = OscBundleBuilder(IMMEDIATELY)

        def msg(address: str, *args) -> None:
            m = OscMessageBuilder(address=address)
            for a in args:
                m.add_arg(a, "s" if isinstance(a, str) else ("i" if isinstance(a, int) else "f"))
            b.add_content(m.build())

        msg("/VMC/Ext/Root/Pos", "root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
        for name, p, r in zip(names, pos.tolist(), q.tolist()):
            msg("/VMC/Ext/Bone/Pos", name, *p, *r)
        msg("/VMC/Ext/T", float(t))
        msg("/VMC/Ext/OK", 1)
        try:
            self.sock.send(b.build().dgram)
        except ConnectionRefusedError:
            pass                 # nobody listening (an ICMP port unreachable came back): not an error for UDP
        except OSError as e:     # a bad route is
            raise ToolpuppetError(f"VMC send to {self.host}:{self.port} failed: {e}") from None
        self.sent += 1

    def close(self) -> None:
        self.sock.close()
