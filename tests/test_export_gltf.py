"""glTF export: re-opened with pygltflib, skin/animation structure, accessor bounds, FK of the node
animation against the core's joints, the hand-to-tool transform constant, and the Khronos glTF
validator (npm gltf-validator) reporting no errors."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.export_gltf import write_glb
from toolpuppet.app.profiles import load_profile
from toolpuppet.app.retarget import GLTF_FROM_WORLD
from toolpuppet.core import Animator, motion
from toolpuppet.core.rotations import quat_to_matrix

g = pytest.importorskip("pygltflib")
ROOT = Path(__file__).resolve().parents[1]
NP_OF = {5126: np.float32, 5123: np.uint16, 5125: np.uint32, 5121: np.uint8}
WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


@pytest.fixture(scope="module", params=["drill", "hammer"])
def exported(request, tmp_path_factory):
    p = load_profile(request.param)
    t = np.arange(90) / 30.0
    pos, q = motion(p.motions[0])(t)
    pose = Animator(p).animate(pos, q, t)
    path = tmp_path_factory.mktemp("gltf") / f"{request.param}.glb"
    write_glb(path, pose, t, p.tool)
    return p, pose, t, path, g.GLTF2.load(str(path))


def read(doc, i):
    acc = doc.accessors[i]
    bv = doc.bufferViews[acc.bufferView]
    blob = doc.binary_blob()
    a = np.frombuffer(blob, NP_OF[acc.componentType], acc.count * WIDTH[acc.type], bv.byteOffset + (acc.byteOffset or 0))
    return a.reshape(acc.count, WIDTH[acc.type]) if WIDTH[acc.type] > 1 else a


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


def gltf_world(doc, n_keys):
    """World 4x4 of every node at every key, from the node rest TRS and the animation channels."""
    n = len(doc.nodes)
    trans = np.array([nd.translation or [0, 0, 0] for nd in doc.nodes], float)[None].repeat(n_keys, 0)
    rot = np.array([nd.rotation or [0, 0, 0, 1] for nd in doc.nodes], float)[None].repeat(n_keys, 0)
    (anim,) = doc.animations
    for c in anim.channels:
        vals = read(doc, anim.samplers[c.sampler].output).astype(float)
        (trans if c.target.path == "translation" else rot)[:, c.target.node] = vals
    local = np.zeros((n_keys, n, 4, 4))
    local[..., :3, :3] = quat_to_matrix(rot / np.linalg.norm(rot, axis=-1, keepdims=True))
    local[..., :3, 3] = trans
    local[..., 3, 3] = 1
    parent = {c: i for i, nd in enumerate(doc.nodes) for c in (nd.children or [])}
    world = np.zeros_like(local)
    done = set()

    def visit(i):
        if i in done:
            return
        if i in parent:
            visit(parent[i])
            world[:, i] = world[:, parent[i]] @ local[:, i]
        else:
            world[:, i] = local[:, i]
        done.add(i)

    for i in range(n):
        visit(i)
    return world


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


def _validator():
    node = shutil.which("node")
    for d in filter(None, [os.environ.get("TOOLPUPPET_GLTF_VALIDATOR"), str(ROOT / ".venv" / "node")]):
        if node and (Path(d) / "node_modules" / "gltf-validator").is_dir():
            return node, d
    return None


def test_khronos_validator_reports_no_errors(exported, tmp_path):
    found = _validator()
    if found is None:
        pytest.skip("the Khronos glTF validator is not installed (make test installs it with npm into .venv/node)")
    node, d = found
    script = tmp_path / "validate.cjs"
    script.write_text("const v = require('gltf-validator'); const fs = require('fs');\n"
                      "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[2])), {maxIssues: 200})"
                      ".then(r => console.log(JSON.stringify(r.issues)));\n")
    env = dict(os.environ, NODE_PATH=str(Path(d) / "node_modules"))
    r = subprocess.run([node, str(script), str(exported[3])], capture_output=True, text=True, env=env, timeout=60)
    assert r.returncode == 0, r.stderr
    issues = json.loads(r.stdout)
    assert issues["numErrors"] == 0, issues["messages"]
    assert issues["numWarnings"] == 0, issues["messages"]
