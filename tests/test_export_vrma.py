"""VRM Animation export: the VRMC_vrm_animation block, a T-pose rest with identity rotations, the
node animation's FK landing on the core's joints and the hands on the grips, the Khronos validator.
(tests/test_browser_vrm.py plays it in three-vrm-animation.)"""

import numpy as np
import pytest

from gltf_helpers import gltf_world, validate
from toolpuppet.app.export_vrma import vrma_document, write_vrma
from toolpuppet.app.profiles import load_profile
from toolpuppet.app.retarget import GLTF_FROM_WORLD, HUMANOID_BONES, HumanoidMotion, vrm_bone_name
from toolpuppet.core import Animator, motion

g = pytest.importorskip("pygltflib")


@pytest.fixture(scope="module", params=["drill", "broom"])
def exported(request, tmp_path_factory):
    p = load_profile(request.param)
    t = np.arange(60) / 30.0
    pos, q = motion(p.motions[0])(t)
    pose = Animator(p).animate(pos, q, t)
    path = tmp_path_factory.mktemp("vrma") / f"{request.param}.vrma"
    write_vrma(path, pose, t)
    return pose, t, path, g.GLTF2.load_binary(str(path))


def test_extension_and_t_pose_rest(exported):
    pose, t, _, doc = exported
    ext = doc.extensions["VRMC_vrm_animation"]
    assert doc.extensionsUsed == ["VRMC_vrm_animation"] and ext["specVersion"] == "1.0"
    bones = ext["humanoid"]["humanBones"]
    assert set(bones) == {vrm_bone_name(b) for b in HUMANOID_BONES.values()}
    assert all(doc.nodes[b["node"]].name == name for name, b in bones.items())
    assert doc.scenes[doc.scene].nodes == [bones["hips"]["node"]] and not doc.meshes
    assert all(nd.rotation is None for nd in doc.nodes)          # identity rest rotations
    rest = {nd.name: np.array(nd.translation) for nd in doc.nodes}
    np.testing.assert_allclose(rest["hips"], GLTF_FROM_WORLD @ pose.skeleton.offsets[0])
    assert rest["leftLowerArm"][0] > 0.2 and rest["rightLowerArm"][0] < -0.2    # T-pose: arms out sideways
    (anim,) = doc.animations
    ti = doc.accessors[anim.samplers[0].input]
    assert ti.count == len(t) and ti.max[0] == pytest.approx(t[-1], abs=1e-6)
    paths = {(doc.nodes[c.target.node].name, c.target.path) for c in anim.channels}
    assert paths == {(b, "rotation") for b in bones} | {("hips", "translation")}


def test_fk_lands_on_the_joints_and_the_grips(exported):
    pose, t, _, doc = exported
    world = gltf_world(doc, len(t))
    name = {nd.name: i for i, nd in enumerate(doc.nodes)}
    for joint, bone in HUMANOID_BONES.items():
        got = world[:, name[vrm_bone_name(bone)], :3, 3]
        assert np.abs(got - pose.position(joint) @ GLTF_FROM_WORLD.T).max() <= 1e-4, joint
    # the grip point sits at the core's constant palm offset in the hand bone's frame
    for side, (target, _) in pose.hand_targets.items():
        prefix = "l_" if side == "left" else "r_"
        hand = world[:, name[vrm_bone_name(HUMANOID_BONES[prefix + "wrist"])]]
        palm_rest = GLTF_FROM_WORLD @ (pose.position(prefix + "hand")[0] - pose.position(prefix + "wrist")[0])
        palm_local = hand[0, :3, :3].T @ palm_rest
        grip = hand[:, :3, 3] + np.einsum("nij,j->ni", hand[:, :3, :3], palm_local)
        assert np.abs(grip - target @ GLTF_FROM_WORLD.T).max() <= 1e-3, side


def test_khronos_validator_reports_no_errors(exported, tmp_path):
    validate(exported[2], tmp_path)


def test_a_motion_is_rooted_at_the_hips_and_ordered():
    with pytest.raises(ValueError, match="hips"):
        HumanoidMotion(("spine", "hips"), ("a", "b"), np.array([1, -1]), np.zeros((2, 3)), np.zeros((1, 2, 3, 3)),
                       np.zeros((1, 3)))
    with pytest.raises(ValueError, match="after its parent"):
        HumanoidMotion(("hips", "chest", "spine"), ("a", "b", "c"), np.array([-1, 2, 0]), np.zeros((3, 3)),
                       np.zeros((1, 3, 3, 3)), np.zeros((1, 3)))
    still = HumanoidMotion(("hips",), ("pelvis",), np.array([-1]), np.array([[0, 0.9, 0]]), np.zeros((0, 1, 3, 3)),
                           np.zeros((0, 3)))
    assert not vrma_document(still, []).animations
