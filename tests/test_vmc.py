"""VMC streaming: a python-osc server on loopback receives the bundles; addresses, humanoid bone
names, Unity's left-handed Y-up values, and `replay --vmc` / `live --vmc` end to end."""

import threading
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.profiles import load_profile
from toolpuppet.app.retarget import HUMANOID_BONES, UNITY_FROM_WORLD
from toolpuppet.app.vmc import VmcSender, parse_hostport, vmc_bones
from toolpuppet.core import Animator, motion
from toolpuppet.core.errors import ToolpuppetError

pytest.importorskip("pythonosc")
from pythonosc.dispatcher import Dispatcher  # noqa: E402
from pythonosc.osc_server import ThreadingOSCUDPServer  # noqa: E402

from polling import wait_for  # noqa: E402

LOGS = Path(__file__).resolve().parents[1] / "replay_logs"


@pytest.fixture
def receiver():
    got = []
    lock = threading.Lock()

    def handler(address, *args):
        with lock:
            got.append((address, args))

    disp = Dispatcher()
    disp.set_default_handler(handler)
    server = ThreadingOSCUDPServer(("127.0.0.1", 0), disp)
    th = threading.Thread(target=server.serve_forever, kwargs={"poll_interval": 0.02}, daemon=True)
    th.start()
    try:
        yield server.server_address[1], got
    finally:
        server.shutdown()
        server.server_close()
        th.join(2)


def test_parse_hostport():
    assert parse_hostport("127.0.0.1:39539") == ("127.0.0.1", 39539)
    assert parse_hostport(":40000") == ("127.0.0.1", 40000)
    assert parse_hostport("localhost") == ("localhost", 39539)
    with pytest.raises(ToolpuppetError):
        parse_hostport("host:0")


def test_frame_received_decoded_and_in_unity_frame(receiver):
    port, got = receiver
    prof = load_profile("bat")
    t = np.arange(5) / 60
    pos, q = motion(prof.motions[0])(t)
    pose = Animator(prof).animate(pos, q, t)
    sender = VmcSender("127.0.0.1", port)
    sender.send_frame(pose, 3, 0.05)
    sender.close()
    n_bones = len(HUMANOID_BONES)
    assert wait_for(lambda: len(got) >= n_bones + 3)
    addrs = [a for a, _ in got]
    assert addrs[0] == "/VMC/Ext/Root/Pos" and got[0][1][0] == "root" and len(got[0][1]) == 8
    bones = {args[0]: np.array(args[1:], float) for a, args in got if a == "/VMC/Ext/Bone/Pos"}
    assert set(bones) == set(HUMANOID_BONES.values())
    assert {"Hips", "Spine", "Chest", "Neck", "Head", "LeftUpperArm", "RightHand", "LeftFoot"} <= set(bones)
    assert all(len(v) == 7 for v in bones.values())
    assert ("/VMC/Ext/OK", (1,)) in got and any(a == "/VMC/Ext/T" for a in addrs)
    # Hips: the pelvis's world position in Unity's frame (x right = −y, y up = z, z forward = x)
    pel = pose.positions[3, pose.skeleton.index("pelvis")]
    np.testing.assert_allclose(bones["Hips"][:3], [-pel[1], pel[2], pel[0]], atol=1e-6)
    assert 0.8 < bones["Hips"][1] < 1.1                           # metres, Y up
    for v in bones.values():
        assert abs(np.linalg.norm(v[3:]) - 1.0) < 1e-5            # unit quaternions (float32)
    names, p, r = vmc_bones(pose)
    np.testing.assert_allclose(bones["RightLowerArm"][3:], r[3, names.index("RightLowerArm")], atol=1e-6)
    # FK of the received local poses (Unity frame) reproduces the wrist's world position
    skel = pose.skeleton
    from toolpuppet.core.rotations import quat_to_matrix
    chain = ["pelvis", "spine1", "spine2", "spine3", "r_clavicle", "r_shoulder", "r_elbow", "r_wrist"]
    m, x = np.eye(3), np.zeros(3)
    for j in chain:
        b = bones[HUMANOID_BONES[j]]
        x = x + m @ b[:3]
        m = m @ quat_to_matrix(b[3:])
    np.testing.assert_allclose(x, UNITY_FROM_WORLD @ pose.positions[3, skel.index("r_wrist")], atol=1e-5)


def test_replay_streams_every_frame(receiver):
    from toolpuppet.app.replay import run_replay
    port, got = receiver
    lines = []
    assert run_replay(str(LOGS / "serial_hammer"), headless=True, t_to=0.3, vmc=f"127.0.0.1:{port}", fast=True,
                      out=lines.append) == 0
    assert "sent 31 VMC frames" in lines[-1]
    assert wait_for(lambda: sum(a == "/VMC/Ext/OK" for a, _ in got) == 31)


def test_live_streams_vmc(receiver):
    from toolpuppet.app.live import run_live
    port, got = receiver
    assert run_live("sim://hammer_strikes", "hammer", 1.0, vmc=f"127.0.0.1:{port}", out=lambda s: None) == 0
    assert wait_for(lambda: sum(a == "/VMC/Ext/OK" for a, _ in got) > 10)
    assert any(a == "/VMC/Ext/Bone/Pos" and args[0] == "RightHand" for a, args in got)


def test_unity_bone_names_of_vrm_bones():
    from toolpuppet.app.vmc import unity_bone_name
    assert unity_bone_name("hips") == "Hips" and unity_bone_name("leftUpperArm") == "LeftUpperArm"
    assert unity_bone_name("leftThumbMetacarpal") == "LeftThumbProximal"
    assert unity_bone_name("rightThumbProximal") == "RightThumbIntermediate"
    assert unity_bone_name("rightThumbDistal") == "RightThumbDistal"


def test_sender_bound_to_the_interface_that_reaches_the_target(receiver):
    """The sender's socket is bound to loopback for a 127.0.0.1 receiver (an unconnected UDP
    socket sent from 0.0.0.0, every interface), and a receiver that is not there is no error."""
    import socket
    port, _got = receiver
    sender = VmcSender("127.0.0.1", port)
    assert sender.local_address[0] == "127.0.0.1" and sender.sock.getsockname()[0] == "127.0.0.1"
    sender.close()
    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    free = probe.getsockname()[1]
    probe.close()
    nobody = VmcSender("localhost", free)
    for _ in range(3):        # the ICMP port-unreachable of the first makes the next send refuse
        nobody.send_values(["Hips"], np.zeros((1, 3)), np.array([[0.0, 0.0, 0.0, 1.0]]), 0.0)
    assert nobody.sent == 3 and nobody.local_address[0] == "127.0.0.1"
    nobody.close()


@pytest.mark.parametrize("kind", ["vrm1", "vrm0", "mixamo"])
def test_vmc_on_a_loaded_avatar_puts_its_bones_where_its_own_tree_does(tmp_path, kind):
    """A receiver that loaded the same model and applies the bundle's local poses (Unity's frame,
    normalised humanoid) finds every humanoid bone where the avatar's own node tree put it."""
    from toolpuppet.app.avatar_motion import avatar_motion, node_world, scene_to_vrm
    pytest.importorskip("toolpuppet.app.avatars.avatar", reason="the avatar loader (app/avatars) is not here")
    from toolpuppet.app.avatars.avatar import load_avatar
    from toolpuppet.app.avatars.make_test import write_test_avatars
    from toolpuppet.app.retarget import UNITY_FROM_VRM
    from toolpuppet.app.profiles import on_avatar
    from toolpuppet.core.rotations import quat_to_matrix

    av = load_avatar(write_test_avatars(tmp_path, kinds=(kind,))[kind])
    prof = on_avatar(load_profile("hammer"), av)
    t = np.arange(20) / 30.0
    pos, q = motion(prof.motions[0])(t)
    pose = Animator(prof).animate(pos, q, t)
    m = avatar_motion(av, pose)
    names, p_loc, q_loc = vmc_bones(m)
    assert names[0] == "Hips" and {"LeftHand", "RightHand", "LeftFoot", "Head"} <= set(names)
    r_loc = quat_to_matrix(q_loc)
    p_w, r_w = np.zeros_like(p_loc), np.zeros_like(r_loc)
    for b, par in enumerate(m.parents):
        if par < 0:
            p_w[:, b], r_w[:, b] = p_loc[:, b], r_loc[:, b]
        else:
            p_w[:, b] = p_w[:, par] + np.einsum("nij,nj->ni", r_w[:, par], p_loc[:, b])
            r_w[:, b] = r_w[:, par] @ r_loc[:, b]
    _, node_pos = node_world(av, pose.world_matrices, pose.positions[:, 0])
    ref = node_pos[:, [av.bones[b] for b in m.bones]] @ (UNITY_FROM_VRM @ scene_to_vrm(av)).T
    np.testing.assert_allclose(p_w, ref, atol=1e-6)


def test_replay_with_an_avatar_streams_its_bones(receiver, tmp_path):
    """`replay --avatar FILE --vmc`: the bundles carry that avatar's humanoid (its finger bones
    too), its hips at the avatar's own hips height."""
    pytest.importorskip("toolpuppet.app.avatars.avatar", reason="the avatar loader (app/avatars) is not here")
    from toolpuppet.app.avatars.make_test import write_test_avatars
    from toolpuppet.app.replay import run_replay

    path = write_test_avatars(tmp_path, kinds=("vrm0",))["vrm0"]
    port, got = receiver
    lines = []
    assert run_replay(str(LOGS / "serial_hammer"), headless=True, t_to=0.2, vmc=f"127.0.0.1:{port}", fast=True,
                      out=lines.append, avatar=str(path)) == 0
    assert wait_for(lambda: sum(a == "/VMC/Ext/OK" for a, _ in got) == 21)
    bones = {args[0]: args[1:] for a, args in got if a == "/VMC/Ext/Bone/Pos"}
    assert {"Hips", "LeftHand", "LeftIndexProximal", "LeftThumbProximal"} <= set(bones)
    assert 0.4 < bones["Hips"][1] < 0.8                             # the 1.3 m child's hips, metres up
