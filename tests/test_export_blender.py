"""Blender imports the exported .glb headless with its own glTF importer: one armature with every
joint as a bone, the skinned mesh bound to it, the tool as its own object, the animation's length,
and the hand bones on the grips at several frames. Skipped, saying so, where blender is absent."""

import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.export_gltf import write_glb
from toolpuppet.app.profiles import load_profile
from toolpuppet.core import Animator, motion

SCRIPT = Path(__file__).resolve().parent / "blender" / "import_glb.py"
# Blender's Z-up frame from ours: its importer turns glTF's +Y up into +Z, so (x, y, z)_blender =
# (x_g, −z_g, y_g) with (x_g, y_g, z_g) = (y, z, x) ours: (y, −x, z).
BLENDER_FROM_WORLD = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])


def _skip_without_numpy(stdout: str) -> None:
    skip = next((x for x in stdout.splitlines() if x.startswith("SKIP ")), None)
    if skip:
        pytest.skip(skip[5:])


def test_blender_imports_armature_mesh_tool_and_animation(tmp_path):
    blender = os.environ.get("TOOLPUPPET_BLENDER") or shutil.which("blender")
    if not blender:
        pytest.skip("blender is not installed (apt-get install blender)")
    prof = load_profile("drill")
    t = np.arange(90) / 30.0
    pos, q = motion(prof.motions[0])(t)
    pose = Animator(prof).animate(pos, q, t)
    path = tmp_path / "drill.glb"
    write_glb(path, pose, t, prof.tool)
    keys = [0, 30, 60, 85]                    # 30 Hz keys that fall on Blender's 24 fps frames
    frames = [k * 24 // 30 for k in keys]
    r = subprocess.run([blender, "-b", "--factory-startup", "--python", str(SCRIPT), "--", str(path),
                        *map(str, frames)], capture_output=True, text=True, timeout=300)
    _skip_without_numpy(r.stdout)
    line = next((x for x in r.stdout.splitlines() if x.startswith("RESULT ")), None)
    assert line, (r.stdout + r.stderr)[-3000:]
    res = json.loads(line[len("RESULT "):])
    (armature, bones), = res["armatures"].items()
    assert set(bones) == set(pose.skeleton.names)
    skinned = [m for m in res["meshes"].values() if m["armature"] == armature]
    assert len(skinned) == 1 and set(skinned[0]["groups"]) == set(pose.skeleton.names)
    assert any(name.startswith("tool_drill") for name in res["meshes"])
    assert res["fps"] == 24 and res["actions"]
    for lo, hi in res["actions"].values():
        assert lo == 0 and hi == pytest.approx((t[-1] - t[0]) * 24, abs=0.01)
    for k, f in zip(keys, frames):
        heads = res["heads"][str(f)]
        for side, (target, _) in pose.hand_targets.items():
            grip = np.array(heads[("l_" if side == "left" else "r_") + "hand"])
            assert np.linalg.norm(grip - BLENDER_FROM_WORLD @ target[k]) <= 0.005, (side, f)
        for joint in ("pelvis", "head", "l_ankle", "r_wrist"):
            np.testing.assert_allclose(heads[joint], BLENDER_FROM_WORLD @ pose.position(joint)[k], atol=0.005)


@pytest.mark.parametrize("kind", ["vrm0", "mixamo"])
def test_blender_imports_an_avatars_glb(tmp_path, kind):
    """The .glb on a loaded avatar's rig (VRM 0.x facing −Z; Mixamo under a 0.01-scaled armature
    with bind rotations): its bones, mesh and the tool come in, and at four frames the hand, hips
    and foot bones stand where the avatar's own tree put them."""
    blender = os.environ.get("TOOLPUPPET_BLENDER") or shutil.which("blender")
    if not blender:
        pytest.skip("blender is not installed (apt-get install blender)")
    pytest.importorskip("toolpuppet.app.avatars.avatar", reason="the avatar loader (app/avatars) is not here")
    from toolpuppet.app.avatar_motion import node_world
    from toolpuppet.app.avatars.make_test import write_test_avatars
    from toolpuppet.app.export_avatar_glb import write_avatar_glb
    from toolpuppet.app.profiles import on_avatar

    prof = on_avatar(load_profile("drill"), write_test_avatars(tmp_path, kinds=(kind,))[kind])
    av = prof.extras["avatar"]
    t = np.arange(90) / 30.0
    pos, q = motion(prof.motions[0])(t)
    pose = Animator(prof).animate(pos, q, t)
    path = tmp_path / f"{kind}_out.glb"
    write_avatar_glb(path, av, pose, t, prof.tool)
    keys = [0, 30, 60, 85]
    frames = [k * 24 // 30 for k in keys]
    r = subprocess.run([blender, "-b", "--factory-startup", "--python", str(SCRIPT), "--", str(path),
                        *map(str, frames)], capture_output=True, text=True, timeout=300)
    _skip_without_numpy(r.stdout)
    line = next((x for x in r.stdout.splitlines() if x.startswith("RESULT ")), None)
    assert line, (r.stdout + r.stderr)[-3000:]
    res = json.loads(line[len("RESULT "):])
    bones = {b for names in res["armatures"].values() for b in names}
    assert {av.node_names[n] for n in av.bones.values()} <= bones
    assert any(m["armature"] for m in res["meshes"].values()) and f"tool_{prof.tool.kind}" in res["meshes"]
    assert any(hi == pytest.approx((t[-1] - t[0]) * 24, abs=0.01) for _, hi in res["actions"].values())
    _, ref = node_world(av, pose.world_matrices, pose.positions[:, 0])
    blender_from_scene = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])   # glTF Y up → Z up
    for k, f in zip(keys, frames):
        heads = res["heads"][str(f)]
        for bone in ("hips", "leftHand", "rightHand", "leftFoot"):
            node = av.bones[bone]
            np.testing.assert_allclose(heads[av.node_names[node]], blender_from_scene @ ref[k, node], atol=0.002,
                                       err_msg=f"{kind} {bone} frame {f}")
