"""Avatar files: the test-avatar generator, the VRM 1.0 / VRM 0.x / glTF loader, the skeleton fitted
to the bind pose, the node-tree retarget, and the one-line errors for bad files."""

from __future__ import annotations

import numpy as np
import pytest

from toolpuppet.app.avatars.avatar import load_avatar
from toolpuppet.app.avatars.make_test import KINDS, avatar_bytes, avatar_document, write_test_avatars
from toolpuppet.core.errors import ConfigError
from toolpuppet.core.node_rig import node_world, retarget
from toolpuppet.core.rotations import quat_from_rotvec, quat_to_matrix
from toolpuppet.core.skeleton import build_skeleton, forward_kinematics


@pytest.fixture(scope="module")
def avatars(tmp_path_factory):
    paths = write_test_avatars(tmp_path_factory.mktemp("avatars"))
    return {k: load_avatar(p) for k, p in paths.items()}


def test_generator_is_deterministic_and_small():
    a, b = avatar_bytes("vrm1"), avatar_bytes("vrm1")
    assert a == b and a[:4] == b"glTF" and len(a) < 200_000


def test_big_option_gives_about_30k_triangles():
    doc = avatar_document("vrm1", triangles=30_000)
    n = doc.accessors[doc.meshes[0].primitives[0].indices].count // 3
    assert 27_000 <= n <= 33_000


def test_formats_and_axis_conventions(avatars):
    assert {k: a.format for k, a in avatars.items()} == {"vrm1": "vrm1", "vrm0": "vrm0", "mixamo": "gltf"}
    for kind, a in avatars.items():
        left = a.bind_world[a.bones["leftHand"], :3, 3]
        # VRM 1.0 and glTF: the model's left on +X, facing +Z; VRM 0.x: left on −X, facing −Z
        assert np.sign(left[0]) == (-1 if kind == "vrm0" else 1)
        toe = a.bind_world[a.bones["leftToes"], :3, 3] - a.bind_world[a.bones["leftFoot"], :3, 3]
        assert np.sign(toe[2]) == (-1 if kind == "vrm0" else 1)
        # in our frame, whatever the file: the left wrist on +Y, the toes ahead (+X), the head up
        fit = a.fit
        names = a.skeleton.names
        assert fit.bind_pos[names.index("l_wrist"), 1] > 0.3
        assert fit.bind_pos[names.index("l_toe"), 0] > fit.bind_pos[names.index("l_ankle"), 0]


def test_mesh_skin_texture_and_unmapped_bones(avatars):
    for a in avatars.values():
        (m,) = a.meshes
        assert m.skin == 0 and m.texture[:8] == b"\x89PNG\r\n\x1a\n" and m.texture_mime == "image/png"
        assert m.uvs.shape == (len(m.positions), 2) and m.normals.shape == m.positions.shape
        np.testing.assert_allclose(m.weights.sum(axis=1), 1.0, atol=1e-6)
        assert len(m.indices) % 3 == 0 and m.indices.max() < len(m.positions)
        assert len(a.skins[0].joints) == len(a.skins[0].inverse_bind)
        mapped = set(a.bones.values())
        unmapped = [a.node_names[j] for j in a.skins[0].joints if j not in mapped]
        assert any("air" in n for n in unmapped) and any("kirt" in n for n in unmapped)
        assert "leftIndexProximal" in a.bones and "rightThumbMetacarpal" in a.bones


def test_skeleton_from_the_bind_pose(avatars):
    """Proportions come from the file: the VRM 1.0 one has short legs and long arms, the VRM 0.x
    one is a 1.3 m child; limbs hang along −Z; the feet stand on the floor."""
    ratios = {}
    for kind, a in avatars.items():
        s = a.skeleton
        arm = s.length("l_elbow") + s.length("l_wrist")
        ratios[kind] = (s.leg_length / s.stature, arm / s.stature)
        for j in ("l_elbow", "l_wrist", "l_knee", "r_ankle"):
            o = s.offsets[s.index(j)]
            assert o[2] < 0 and abs(o[0]) < 1e-12 and abs(o[1]) < 1e-12
        assert s.ankle_height > 0.0 and 0.0 < s.toe_height < s.ankle_height
    assert ratios["vrm1"][0] < 0.9 * ratios["mixamo"][0]
    assert ratios["vrm1"][1] > 1.1 * ratios["mixamo"][1]
    assert abs(avatars["vrm0"].skeleton.stature - 1.3) < 0.02
    assert abs(avatars["mixamo"].skeleton.stature - 1.85) < 0.05
    d = build_skeleton()
    assert d.foot_length == pytest.approx(0.152 * 1.75) and d.leg_length == pytest.approx(0.491 * 1.75)


def _bind_pose(a):
    """Our skeleton in the avatar's bind pose: world rotations = the rest rotations."""
    fit = a.fit
    return fit.rest_rot[None], fit.bind_pos[None, 0]


def test_bind_pose_gives_the_bind_locals(avatars):
    for a in avatars.values():
        rot, pelvis = _bind_pose(a)
        local, root_t = retarget(a.rig, rot, pelvis)
        np.testing.assert_allclose(local[0], quat_to_matrix(a.bind_r), atol=1e-9)
        np.testing.assert_allclose(root_t[0], a.bind_t[a.bones["hips"]], atol=1e-9)


def test_mapped_bones_land_on_our_joints_in_any_pose(avatars):
    """Random local rotations on our fitted skeleton → the avatar's own FK puts every mapped bone on
    its joint (scene frame), hands included, and unmapped bones keep their bind local rotations."""
    rng = np.random.default_rng(3)
    for a in avatars.values():
        s = a.skeleton
        n = 6
        base = np.swapaxes(a.fit.rest_rot[s.parents.clip(0)], -1, -2) @ a.fit.rest_rot    # bind locals
        base[0] = a.fit.rest_rot[0]
        local = base @ quat_to_matrix(quat_from_rotvec(rng.normal(0, 0.4, (n, s.n_joints, 3))))
        pos, rot = forward_kinematics(s, np.broadcast_to(a.fit.bind_pos[0], (n, 3)), local)
        node_local, root_t = retarget(a.rig, rot, pos[:, 0])
        w_rot, w_pos = node_world(a.rig, node_local, root_t)
        for joint, node in a.joint_nodes.items():
            expect = pos[:, s.index(joint)] @ a.axes.T + a.origin
            np.testing.assert_allclose(w_pos[:, node], expect, atol=1e-9, err_msg=f"{a.format} {joint}")
        finger = a.bones["leftIndexIntermediate"]
        np.testing.assert_allclose(node_local[:, finger], np.broadcast_to(quat_to_matrix(a.bind_r[finger]), (n, 3, 3)),
                                   atol=1e-9)


# Bad input: one line naming the file and the bone / byte offset.

def _write(tmp_path, name, doc):
    p = tmp_path / name
    p.write_bytes(b"".join(doc.save_to_bytes()))
    return p


def _error(path) -> str:
    with pytest.raises(ConfigError) as e:
        load_avatar(path)
    msg = str(e.value)
    assert "\n" not in msg and str(path) in msg
    return msg


def test_vrm_missing_a_required_bone(tmp_path):
    doc = avatar_document("vrm1")
    del doc.extensions["VRMC_vrm"]["humanoid"]["humanBones"]["leftUpperLeg"]
    assert "leftUpperLeg" in _error(_write(tmp_path, "a.vrm", doc))
    doc = avatar_document("vrm0")
    bones = doc.extensions["VRM"]["humanoid"]["humanBones"]
    doc.extensions["VRM"]["humanoid"]["humanBones"] = [b for b in bones if b["bone"] != "rightHand"]
    assert "rightHand" in _error(_write(tmp_path, "b.vrm", doc))


def test_vrm_bone_pointing_at_no_node(tmp_path):
    doc = avatar_document("vrm1")
    doc.extensions["VRMC_vrm"]["humanoid"]["humanBones"]["head"]["node"] = 999
    msg = _error(_write(tmp_path, "a.vrm", doc))
    assert "head" in msg and "999" in msg


def test_gltf_with_no_skin(tmp_path):
    doc = avatar_document("mixamo")
    doc.skins = []
    for n in doc.nodes:
        n.skin = None
    assert "no skinned mesh" in _error(_write(tmp_path, "a.glb", doc))


def test_gltf_with_unnamed_bones(tmp_path):
    doc = avatar_document("mixamo")
    for k, n in enumerate(doc.nodes):
        n.name = f"bone{k}"
    assert "required humanoid bone 'hips'" in _error(_write(tmp_path, "a.glb", doc))


def test_bone_map_naming_a_missing_bone(tmp_path):
    (tmp_path / "m.glb").write_bytes(avatar_bytes("mixamo"))
    doc = avatar_document("mixamo")
    names = {n.name for n in doc.nodes}
    assert "mixamorig:Hips" in names
    toml = tmp_path / "avatar.toml"
    toml.write_text('model = "m.glb"\n[bones]\nhips = "mixamorig:Hips"\nleftHand = "mixamorig:LeftPalm"\n')
    msg = _error(toml)
    assert "bones.leftHand" in msg and "mixamorig:LeftPalm" in msg


def test_bone_map_loads_a_renamed_rig(tmp_path):
    """An explicit map drives the same skeleton as the names do."""
    doc = avatar_document("mixamo")
    for n in doc.nodes:
        n.name = (n.name or "").replace("mixamorig:", "Bip01_")
    _write(tmp_path, "m.glb", doc)
    from toolpuppet.app.avatars.bone_maps import _MIXAMO

    lines = [f'{bone} = "Bip01_{name}"' for name, bone in _MIXAMO.items() if "Ring" not in bone and "Little" not in bone]
    (tmp_path / "a.toml").write_text('model = "m.glb"\n[bones]\n' + "\n".join(lines) + "\n")
    a = load_avatar(tmp_path / "a.toml")
    b = load_avatar(write_test_avatars(tmp_path / "ref", kinds=("mixamo",))["mixamo"])
    np.testing.assert_allclose(a.skeleton.offsets, b.skeleton.offsets, atol=1e-12)


def test_not_a_gltf_file(tmp_path):
    p = tmp_path / "notes.vrm"
    p.write_bytes(b"PK\x03\x04 a zip, not a model")
    assert "not a glTF file" in _error(p)


def test_truncated_glb(tmp_path):
    data = avatar_bytes("vrm1")
    p = tmp_path / "cut.vrm"
    p.write_bytes(data[:50_000])
    msg = _error(p)
    assert "truncated at byte 50000" in msg and str(len(data)) in msg


def test_bad_json_chunk(tmp_path):
    data = bytearray(avatar_bytes("vrm1"))
    data[20:24] = b"#?!x"
    p = tmp_path / "bad.vrm"
    p.write_bytes(bytes(data))
    assert "not valid at byte 20" in _error(p)


def test_every_kind_is_generated(tmp_path):
    paths = write_test_avatars(tmp_path)
    assert set(paths) == set(KINDS) and all(p.stat().st_size > 50_000 for p in paths.values())
    assert not list(tmp_path.glob("*.tmp"))


def test_optional_bones_missing_still_land_exactly(tmp_path):
    """A VRM without chest, upper chest, neck, shoulders and toes: the missing joints sit where the
    avatar's tree stays exact, so the mapped bones still land on our joints."""
    doc = avatar_document("vrm1")
    bones = doc.extensions["VRMC_vrm"]["humanoid"]["humanBones"]
    for b in ("chest", "upperChest", "neck", "leftShoulder", "rightShoulder", "leftToes", "rightToes"):
        del bones[b]
    a = load_avatar(_write(tmp_path, "sparse.vrm", doc))
    assert a.fit.driver["spine1"] == "spine3" and "neck" not in a.fit.present
    test_mapped_bones_land_on_our_joints_in_any_pose({"sparse": a})


def test_non_uniform_scale_on_the_rig(tmp_path):
    doc = avatar_document("mixamo")
    doc.nodes[0].scale = [0.01, 0.02, 0.01]                # the Armature above the hips
    msg = _error(_write(tmp_path, "a.glb", doc))
    assert "nodes[0] (Armature)" in msg and "scale" in msg


def test_unity_humanoid_names(tmp_path):
    """Unity's HumanBodyBones names map too, its thumbs (Proximal, Intermediate, Distal) onto VRM 1.0's."""
    doc = avatar_document("vrm1")
    bones = doc.extensions["VRMC_vrm"]["humanoid"]["humanBones"]
    unity = {f"{s}ThumbMetacarpal": f"{s.title()}ThumbProximal" for s in ("left", "right")}
    unity.update({f"{s}ThumbProximal": f"{s.title()}ThumbIntermediate" for s in ("left", "right")})
    for bone, v in bones.items():
        doc.nodes[v["node"]].name = unity.get(bone, bone[0].upper() + bone[1:])
    doc.extensions, doc.extensionsUsed = {}, []
    a = load_avatar(_write(tmp_path, "unity.glb", doc))
    assert a.format == "gltf"
    assert a.bones == {b: v["node"] for b, v in bones.items()}


@pytest.mark.parametrize("fmt", ["datauri", "binfile"])
def test_gltf_json_with_its_buffer_apart(tmp_path, fmt):
    """A .gltf (JSON) whose buffer is a data URI or a .bin file next to it reads like the .glb."""
    import pygltflib as g

    doc = avatar_document("mixamo")
    if fmt == "datauri":
        doc.convert_buffers(g.BufferFormat.DATAURI)
    else:
        (tmp_path / "m data.bin").write_bytes(doc.binary_blob())
        doc.buffers[0].uri = "m%20data.bin"
    path = tmp_path / "m.gltf"
    doc.save_json(str(path))
    a = load_avatar(path)
    b = load_avatar(_write(tmp_path, "m.glb", avatar_document("mixamo")))
    np.testing.assert_allclose(a.skeleton.offsets, b.skeleton.offsets, atol=1e-12)
    assert a.meshes[0].texture == b.meshes[0].texture


def test_compressed_mesh_is_refused(tmp_path):
    doc = avatar_document("vrm1")
    doc.extensionsRequired = ["KHR_draco_mesh_compression"]
    assert "KHR_draco_mesh_compression (Draco-compressed meshes) is not read" in _error(_write(tmp_path, "d.vrm", doc))


def test_facing_read_off_a_plain_gltf_and_checked_for_vrm(tmp_path):
    """A Mixamo-named glTF turned to face −Z reads as facing −Z (same skeleton); a VRM 1.0 whose
    model faces −Z (against its spec) is refused naming the bone."""
    doc = avatar_document("mixamo")
    doc.nodes[0].rotation = [0.0, 1.0, 0.0, 0.0]          # the Armature turned a half turn about Y
    a = load_avatar(_write(tmp_path, "back.glb", doc))
    b = load_avatar(_write(tmp_path, "front.glb", avatar_document("mixamo")))
    np.testing.assert_allclose(a.axes, np.diag([-1.0, 1.0, -1.0]) @ b.axes)
    np.testing.assert_allclose(a.skeleton.offsets, b.skeleton.offsets, atol=1e-9)
    doc = avatar_document("vrm1")
    for n in doc.nodes:
        if n.translation and n.name != "body":
            n.translation = [-n.translation[0], n.translation[1], -n.translation[2]]
    assert "leftUpperArm is on the model's right" in _error(_write(tmp_path, "turned.vrm", doc))


def test_bone_map_missing_a_required_bone_names_the_map(tmp_path):
    (tmp_path / "m.glb").write_bytes(avatar_bytes("mixamo"))
    (tmp_path / "rig.toml").write_text('model = "m.glb"\n[bones]\nhips = "mixamorig:Hips"\n')
    msg = _error(tmp_path / "rig.toml")
    assert msg.startswith(f"{tmp_path / 'rig.toml'}: bones: required humanoid bone 'spine' is missing")


def test_a_model_in_centimetres_is_refused(tmp_path):
    doc = avatar_document("mixamo")
    doc.nodes[0].scale = [1.0, 1.0, 1.0]        # the Armature's 0.01 dropped: bones in centimetres
    msg = _error(_write(tmp_path, "cm.glb", doc))
    assert "m tall" in msg and "centimetres" in msg
