"""glTF export: re-opened with pygltflib, skin/animation structure, accessor bounds, FK of the node
animation against the core's joints, the hand-to-tool transform constant, and the Khronos glTF
validator (npm gltf-validator) reporting no errors."""

import numpy as np
import pytest

from toolpuppet.app.export_gltf import write_glb
from toolpuppet.app.profiles import load_profile
from gltf_helpers import gltf_world, read, validate
from toolpuppet.app.retarget import GLTF_FROM_WORLD, HUMANOID_BONES, vrm_bone_name
from toolpuppet.core import Animator, motion

g = pytest.importorskip("pygltflib")


@pytest.fixture(scope="module", params=["drill", "hammer"])
def exported(request, tmp_path_factory):
    p = load_profile(request.param)
    t = np.arange(90) / 30.0
    pos, q = motion(p.motions[0])(t)
    pose = Animator(p).animate(pos, q, t)
    path = tmp_path_factory.mktemp("gltf") / f"{request.param}.glb"
    write_glb(path, pose, t, p.tool)
    return p, pose, t, path, g.GLTF2.load(str(path))


def test_structure_skin_and_animation(exported):
    prof, pose, t, _, doc = exported
    skel = pose.skeleton
    assert doc.asset.version == "2.0" and len(doc.skins) == 1
    skin = doc.skins[0]
    assert len(skin.joints) == len(set(skin.joints)) == skel.n_joints
    assert [doc.nodes[j].name for j in skin.joints] == list(skel.names)
    ibm = read(doc, skin.inverseBindMatrices)
    assert ibm.shape == (skel.n_joints, 16) and doc.accessors[skin.inverseBindMatrices].type == "MAT4"
    mesh_nodes = [n for n in doc.nodes if n.mesh is not None]
    avatar = [n for n in mesh_nodes if n.skin == 0]
    tool = [n for n in mesh_nodes if n.skin is None]
    assert len(avatar) == 1 and len(tool) == 1 and tool[0].name.startswith("tool")
    prim = doc.meshes[avatar[0].mesh].primitives[0]
    for attr in ("POSITION", "NORMAL", "JOINTS_0", "WEIGHTS_0"):
        assert getattr(prim.attributes, attr) is not None
    pos_acc = doc.accessors[prim.attributes.POSITION]
    v = read(doc, prim.attributes.POSITION)
    np.testing.assert_allclose(pos_acc.min, v.min(0), rtol=0, atol=0)
    np.testing.assert_allclose(pos_acc.max, v.max(0), rtol=0, atol=0)
    w = read(doc, prim.attributes.WEIGHTS_0)
    np.testing.assert_allclose(w.sum(1), 1.0)
    assert read(doc, prim.attributes.JOINTS_0).max() < skel.n_joints
    # the skinned mesh node is a scene root, not under a joint, and has no transform of its own
    scene_roots = doc.scenes[doc.scene].nodes
    assert doc.nodes.index(avatar[0]) in scene_roots and avatar[0].translation is None
    (anim,) = doc.animations
    inputs = {s.input for s in anim.samplers}
    assert len(inputs) == 1
    ti = doc.accessors[inputs.pop()]
    assert ti.count == len(t) and ti.min == [0.0] and ti.max[0] == pytest.approx(t[-1] - t[0], abs=1e-5)
    targets = {(c.target.node, c.target.path) for c in anim.channels}
    assert {(j, "rotation") for j in skin.joints} <= targets and (skin.skeleton, "translation") in targets
    tool_i = doc.nodes.index(tool[0])
    assert {(tool_i, "translation"), (tool_i, "rotation")} <= targets
    for s in anim.samplers:
        assert s.interpolation == "LINEAR" and doc.accessors[s.output].count == ti.count


def test_fk_of_the_node_animation_gives_the_joints(exported):
    _, pose, t, _, doc = exported
    world = gltf_world(doc, len(t))
    skin = doc.skins[0]
    got = world[:, skin.joints][..., :3, 3]
    ref = pose.positions @ GLTF_FROM_WORLD.T
    assert np.abs(got - ref).max() <= 1e-3
    # skinning at the rest pose: joint world x inverse bind = identity
    ibm = read(doc, skin.inverseBindMatrices).reshape(-1, 4, 4).transpose(0, 2, 1)
    rest = np.array([np.eye(4)] * len(skin.joints))
    for j, nd in enumerate(doc.nodes[: len(skin.joints)]):
        rest[j, :3, 3] = nd.translation
    for j, p in enumerate(pose.skeleton.parents):
        if p >= 0:
            rest[j] = rest[p] @ rest[j]
    np.testing.assert_allclose(rest @ ibm, np.broadcast_to(np.eye(4), rest.shape), atol=1e-6)


def test_hand_holds_the_tool_rigidly(exported):
    prof, pose, t, _, doc = exported
    world = gltf_world(doc, len(t))
    tool_i = next(i for i, nd in enumerate(doc.nodes) if nd.name.startswith("tool"))
    contact = np.r_[GLTF_FROM_WORLD @ prof.tool.contact, 1.0]
    for side in prof.hands:
        hand = doc.skins[0].joints[pose.skeleton.index(("l_" if side == "left" else "r_") + "hand")]
        rel = np.linalg.inv(world[:, hand]) @ world[:, tool_i]
        for point in (np.array([0, 0, 0, 1.0]), contact):
            p = rel @ point
            assert np.abs(p - p[0]).max() <= 1e-3                     # constant to 1 mm over the clip


def test_the_glb_is_a_vrm_in_t_pose(exported):
    """VRMC_vrm maps every humanoid bone to its joint node; at rest the arms stand out sideways."""
    _, pose, _, _, doc = exported
    skel = pose.skeleton
    assert "VRMC_vrm" in doc.extensionsUsed
    vrm = doc.extensions["VRMC_vrm"]
    assert vrm["specVersion"] == "1.0" and vrm["meta"]["name"] and vrm["meta"]["licenseUrl"]
    bones = vrm["humanoid"]["humanBones"]
    assert {doc.nodes[b["node"]].name for b in bones.values()} == set(HUMANOID_BONES) & set(skel.names)
    for joint, bone in HUMANOID_BONES.items():
        assert doc.nodes[bones[vrm_bone_name(bone)]["node"]].name == joint
    node = {nd.name: np.array(nd.translation or [0, 0, 0], float) for nd in doc.nodes}
    for side, sign in (("l_", 1.0), ("r_", -1.0)):        # glTF +X is the character's left
        for j in ("elbow", "wrist", "hand"):
            off = node[side + j]
            assert sign * off[0] > 0.04 and abs(off[1]) < 1e-9, (side + j, off)


def test_khronos_validator_reports_no_errors(exported, tmp_path):
    validate(exported[3], tmp_path)
