"""Exports on a loaded avatar's rig (the project's test avatars: VRM 1.0, VRM 0.x facing −Z with an
A-pose bind, a Mixamo-named glTF under a 0.01-scaled armature): the .glb is the avatar's own model
with the animation and the tool added (its extension kept, the Khronos validator adding nothing to
what it says of the source model, the node animation's FK equal to the avatar's own tree, the tool
placed at the tracked pose); the .vrma's FK and the BVH (re-read by bvhio) put the bones there too, under
the model's names for BVH. (tests/test_browser_vrm.py plays them in three-vrm.)"""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from gltf_helpers import ROOT, gltf_world
from toolpuppet.app.avatar_motion import avatar_motion, node_world, scene_to_vrm
from toolpuppet.app.export_bvh import write_bvh
from toolpuppet.app.export_vrma import write_vrma
from toolpuppet.app.profiles import load_profile
from toolpuppet.core import Animator, motion
from toolpuppet.core.rotations import quat_to_matrix

g = pytest.importorskip("pygltflib")
pytest.importorskip("toolpuppet.app.avatars.avatar", reason="the avatar loader (app/avatars) is not here")
from toolpuppet.app.avatars.avatar import load_avatar  # noqa: E402
from toolpuppet.app.avatars.make_test import write_test_avatars  # noqa: E402
from toolpuppet.app.export_avatar_glb import write_avatar_glb  # noqa: E402
from toolpuppet.app.profiles import on_avatar  # noqa: E402


@pytest.fixture(scope="module")
def avatars(tmp_path_factory):
    return write_test_avatars(tmp_path_factory.mktemp("avatars"))


@pytest.fixture(scope="module", params=["vrm1", "vrm0", "mixamo"])
def solved(request, avatars, tmp_path_factory):
    av = load_avatar(avatars[request.param])
    prof = on_avatar(load_profile("drill"), av)
    t = np.arange(45) / 30.0
    pos, q = motion(prof.motions[0])(t)
    pose = Animator(prof).animate(pos, q, t)
    out = tmp_path_factory.mktemp("out")
    return request.param, av, prof, pose, t, out


def test_glb_is_the_avatars_model_animated_with_the_tool(solved):
    kind, av, prof, pose, t, out = solved
    path = out / f"{kind}.glb"
    write_avatar_glb(path, av, pose, t, prof.tool)
    doc = g.GLTF2.load_binary(str(path))
    src = g.GLTF2.load(str(av.path)) if str(av.path).endswith(".glb") else g.GLTF2.load_binary(str(av.path))
    assert [n.name for n in doc.nodes[:len(src.nodes)]] == [n.name for n in src.nodes]
    assert set(src.extensionsUsed or []) == set(doc.extensionsUsed or [])
    assert len(doc.skins) == len(src.skins) and len(doc.meshes) == len(src.meshes) + 1
    (tool_i,) = [i for i, n in enumerate(doc.nodes) if n.name == f"tool_{prof.tool.kind}"]
    assert tool_i in doc.scenes[doc.scene].nodes
    assert doc.animations[0].name == "session"
    world = gltf_world(doc, len(t))
    _, ref = node_world(av, pose.world_matrices, pose.positions[:, 0])
    nodes = sorted(av.bones.values())
    np.testing.assert_allclose(world[:, nodes][..., :3, 3], ref[:, nodes], atol=1e-4)
    # the tool node is the tracked tool pose in the scene frame: x_s = A (R v + p) + o
    a, o = np.asarray(av.axes), np.asarray(av.origin)
    np.testing.assert_allclose(world[:, tool_i, :3, 3], pose.tool_pos @ a.T + o, atol=1e-5)
    tv = np.array([[0.3, 0.0, 0.0], [0.0, 0.1, 0.05]])                   # two points of the tool's frame
    got = np.einsum("nij,kj->nki", world[:, tool_i, :3, :3], tv @ a.T)
    ref_r = quat_to_matrix(pose.tool_quat / np.linalg.norm(pose.tool_quat, axis=-1, keepdims=True))
    np.testing.assert_allclose(got, np.einsum("ij,nkj->nki", a, np.einsum("nij,kj->nki", ref_r, tv)), atol=1e-5)


def _issues(node, modules, path):
    script = ("const v = require('gltf-validator'); const fs = require('fs');"
              "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])), {maxIssues: 0})"
              ".then(r => console.log(JSON.stringify(r.issues)));")
    r = subprocess.run([node, "-e", script, str(path)], capture_output=True, text=True, timeout=60,
                       env=dict(os.environ, NODE_PATH=str(modules)))
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_khronos_validator_adds_nothing_to_the_source_models_report(solved):
    node, modules = shutil.which("node"), Path(ROOT) / ".venv" / "node" / "node_modules"
    if not node or not (modules / "gltf-validator").is_dir():
        pytest.skip("the Khronos glTF validator is not installed (make test installs it with npm into .venv/node)")
    kind, av, prof, pose, t, out = solved
    path = out / f"{kind}_v.glb"
    write_avatar_glb(path, av, pose, t, prof.tool)
    got, src = _issues(node, modules, path), _issues(node, modules, av.path)
    assert got["numErrors"] == 0, got["messages"][:5]
    assert {m["code"] for m in got["messages"]} <= {m["code"] for m in src["messages"]}, got["messages"][:5]


def test_vrma_and_bvh_put_the_bones_where_the_avatars_tree_does(solved):
    bvhio = pytest.importorskip("bvhio")
    kind, av, prof, pose, t, out = solved
    m = avatar_motion(av, pose)
    f = scene_to_vrm(av)
    _, ref = node_world(av, pose.world_matrices, pose.positions[:, 0])
    ref = ref[:, [av.bones[b] for b in m.bones]] @ f.T                  # VRM 1.0 frame
    write_vrma(out / f"{kind}.vrma", m, t)
    doc = g.GLTF2.load_binary(str(out / f"{kind}.vrma"))
    world = gltf_world(doc, len(t))
    np.testing.assert_allclose(world[:, :len(m.bones), :3, 3], ref, atol=1e-4)
    write_bvh(out / f"{kind}.bvh", m, 30.0)
    root = bvhio.readAsHierarchy(str(out / f"{kind}.bvh"))
    joints = {j.Name: j for j, _, _ in root.layout()}
    assert set(joints) == set(m.names) and root.Name == av.node_names[av.bones["hips"]]
    for k in (0, 20, 44):
        root.loadPose(k)
        got = np.array([joints[n].PositionWorld for n in m.names])
        np.testing.assert_allclose(got, ref[k], atol=1e-3)


def test_replay_exports_on_the_avatar_given(avatars, tmp_path):
    """`toolpuppet replay … --avatar FILE --export …`: each export on that avatar's rig."""
    from toolpuppet.app.replay import export, replay_session

    rep = replay_session(ROOT / "replay_logs" / "serial_hammer", None, progress=False, avatar=str(avatars["vrm0"]),
                         t_to=2.0)
    av = rep.profile.extras["avatar"]
    lines = [export(rep, tmp_path / name) for name in ("a.glb", "a.vrma", "a.bvh")]
    assert all(av.name in line for line in lines), lines
    doc = g.GLTF2.load_binary(str(tmp_path / "a.glb"))
    assert "VRM" in doc.extensionsUsed and doc.animations[0].name == "session"
    vrma = g.GLTF2.load_binary(str(tmp_path / "a.vrma"))
    assert set(vrma.extensions["VRMC_vrm_animation"]["humanoid"]["humanBones"]) == set(av.bones)
    text = (tmp_path / "a.bvh").read_text()
    assert f"ROOT {av.node_names[av.bones['hips']]}\n" in text
