"""The viewer's skinned-mesh path (EGL): GPU linear blend skinning equals the CPU sum on random
four-joint weights, our own avatar as a skinned mesh follows the pose's joints, textures land the
way glTF's uv says, and the renderer draws the skinned avatar in place of the mannequin."""

import numpy as np
import pytest

from toolpuppet.app.export_gltf import avatar_mesh, rest_world
from toolpuppet.app.profiles import load_profile
from toolpuppet.core import MOTIONS, Animator
from toolpuppet.core.rotations import quat_from_rotvec, quat_to_matrix

moderngl = pytest.importorskip("moderngl")
from toolpuppet.app.viewer import SceneFrame, project  # noqa: E402
from toolpuppet.app.viewer.shaders import SKINNED_VS  # noqa: E402
from toolpuppet.app.viewer.skinned import (MeshPart, SkinnedAvatar, SkinnedDrawer, SkinnedMesh,  # noqa: E402
                                           own_avatar, skin_positions)
from viewer_helpers import H, W, renderer  # noqa: E402,F401  (the shared module fixture)



def drill_pose():
    p = load_profile("drill")
    t = np.arange(0.0, 0.6, 1 / 60)
    pos, q = MOTIONS[p.motions[0]](t)
    return p, Animator(p).animate(pos, q, t)


def random_mesh(rng, n_verts=500, n_joints=40):
    """Random vertices on four random joints each, weights summing to 1, random rigid bind."""
    joints = np.stack([rng.choice(n_joints, 4, replace=False) for _ in range(n_verts)])
    w = rng.random((n_verts, 4)) ** 2
    ibm = rigid(rng, n_joints)
    return SkinnedMesh(rng.normal(size=(n_verts, 3)), rng.normal(size=(n_verts, 3)), rng.random((n_verts, 2)),
                       joints, w / w.sum(1, keepdims=True), np.arange(n_verts - n_verts % 3),
                       (MeshPart(0, n_verts - n_verts % 3),), ibm)


def rigid(rng, k):
    m = np.broadcast_to(np.eye(4), (k, 4, 4)).copy()
    m[:, :3, :3] = quat_to_matrix(quat_from_rotvec(rng.normal(size=(k, 3))))
    m[:, :3, 3] = rng.normal(size=(k, 3))
    return m


def test_gpu_skinning_equals_the_cpu_sum(renderer):
    rng = np.random.default_rng(7)
    mesh = random_mesh(rng)
    world = rigid(rng, len(mesh.inverse_bind))
    avatar = SkinnedAvatar(mesh, lambda pose, i: world)
    drawer = SkinnedDrawer(renderer.ctx, avatar)
    try:
        drawer.upload(None, 0)
        prog = renderer.ctx.program(vertex_shader=SKINNED_VS, varyings=["v_p", "v_n"])
        prog["u_joints"].value = 0
        vao = renderer.ctx.vertex_array(prog, [(drawer._vbo, "3f 3f 2x4 4f 4f", "in_pos", "in_n", "in_j", "in_w")])
        out = renderer.ctx.buffer(reserve=len(mesh.positions) * 24)
        drawer.joint_tex.use(0)
        renderer._fbo.use()                      # a surfaceless EGL context draws into a framebuffer only
        vao.transform(out, moderngl.POINTS, vertices=len(mesh.positions))
        got = np.frombuffer(out.read(), "f4").reshape(-1, 2, 3)
        skin = world @ mesh.inverse_bind
        np.testing.assert_allclose(got[:, 0], skin_positions(mesh, skin), atol=2e-5)
        blended = np.einsum("vk,vkij->vij", mesh.weights, skin[mesh.joints])[:, :3, :3]
        np.testing.assert_allclose(got[:, 1], np.einsum("vij,vj->vi", blended, mesh.normals), atol=2e-5)
        for r in (vao, out, prog):
            r.release()
    finally:
        drawer.release()


def test_own_avatar_follows_the_joints():
    """Skinning the T-pose-bound boxes with the pose gives the arms-down boxes moved rigidly by
    each vertex's joint: p_j + W_j (v − rest_j) (an independent construction)."""
    p, pose = drill_pose()
    skel = pose.skeleton
    avatar = own_avatar(skel)
    v, _, _, vj = avatar_mesh(skel)
    for i in (0, 17, len(pose) - 1):
        got = skin_positions(avatar.mesh, avatar.skin_matrices(pose, i))
        ref = pose.positions[i][vj] + np.einsum("nij,nj->ni", pose.world_matrices[i][vj], v - rest_world(skel)[vj])
        np.testing.assert_allclose(got, ref, atol=1e-9)


def test_renderer_draws_the_skinned_avatar_instead_of_the_mannequin(renderer):
    p, pose = drill_pose()
    renderer.set_profile(p)
    renderer.camera.reset()
    renderer.set_avatar(None)
    mannequin = renderer.render_image(SceneFrame(pose), id_mode=True)
    renderer.set_avatar(own_avatar(p.skeleton))
    try:
        ids = renderer.render_image(SceneFrame(pose), id_mode=True)
        draws = renderer.frame_draw_calls
    finally:
        renderer.set_avatar(None)
    body = (ids[..., 0] > 128) & (ids[..., 1] < 128) & (ids[..., 2] < 128)
    hand = (ids[..., 1] > 128) & (ids[..., 0] < 128) & (ids[..., 2] < 128)
    assert not hand.any() and (mannequin[..., 1] > 128).any()       # the mannequin's hands are gone
    assert body.sum() > 0.02 * W * H and (ids != mannequin).any()
    skel = pose.skeleton
    pts = pose.positions[-1][skel.indices(["pelvis", "spine3", "head", "l_knee", "r_wrist"])]
    px, _ = project(renderer.view_projection(), pts, W, H)
    for x, y in np.round(px).astype(int):
        win = body[max(y - 3, 0):y + 4, max(x - 3, 0):x + 4]
        assert win.any() or (ids[max(y - 3, 0):y + 4, max(x - 3, 0):x + 4, 2] > 128).any(), (x, y)
    assert draws > 0


def test_texture_uv_is_glTF_oriented(renderer):
    """A quad over the view with a texture red in its top half, blue below: glTF's uv (0, 0) is the image's
    top-left, so the top of the screen shows the first row."""
    ctx = renderer.ctx
    quad = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], float)
    uv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], float)
    tex = np.zeros((16, 16, 4), np.uint8)
    tex[:8] = (255, 0, 0, 255)
    tex[8:] = (0, 0, 255, 255)
    mesh = SkinnedMesh(quad, np.tile([0.0, 0.0, 1.0], (4, 1)), uv, np.zeros((4, 4), int), np.tile([1.0, 0, 0, 0], (4, 1)),
                       np.array([0, 1, 2, 0, 2, 3]), (MeshPart(0, 6, texture=0, shade=(1.0, 1.0, 1.0)),),
                       np.eye(4)[None], (tex,))
    drawer = SkinnedDrawer(ctx, SkinnedAvatar(mesh, lambda pose, i: np.eye(4)[None]))
    fbo = ctx.simple_framebuffer((8, 8))
    try:
        fbo.use()
        ctx.viewport = (0, 0, 8, 8)
        ctx.enable_only(moderngl.NOTHING)
        fbo.clear(0, 0, 0, 1)
        drawer.upload(None, 0)
        drawer.draw(np.eye(4, dtype="f4").tobytes(), (0.0, 0.0, 5.0), (0.0, 0.0, 1.0))
        img = np.frombuffer(fbo.read(components=3), np.uint8).reshape(8, 8, 3)[::-1]
        top, bottom = img[1, 4].astype(int), img[6, 4].astype(int)
        assert top[0] > 150 and top[2] < 60, top
        assert bottom[2] > 150 and bottom[0] < 60, bottom
    finally:
        fbo.release()
        drawer.release()


def test_a_profile_on_a_loaded_avatar_is_drawn_with_its_mesh(renderer, tmp_path):
    pytest.importorskip("toolpuppet.app.avatars.avatar", reason="the avatar loader (app/avatars) is not here")
    from toolpuppet.app.avatars.make_test import write_test_avatars
    from toolpuppet.app.profiles import on_avatar

    prof = on_avatar(load_profile("hammer"), write_test_avatars(tmp_path, kinds=("vrm1",))["vrm1"])
    t = np.arange(0.0, 0.3, 1 / 60)
    pos, q = MOTIONS[prof.motions[0]](t)
    pose = Animator(prof).animate(pos, q, t)
    renderer.set_profile(prof)
    renderer.camera.reset()
    try:
        assert renderer.skinned is not None and renderer.skinned.avatar.source is prof.extras["avatar"]
        drawer = renderer.skinned
        renderer.set_profile(on_avatar(load_profile("drill"), prof.extras["avatar"]))
        assert renderer.skinned is drawer                           # the same avatar: built once
        renderer.set_profile(prof)
        ids = renderer.render_image(SceneFrame(pose), id_mode=True)
        body = (ids[..., 0] > 128) & (ids[..., 1] < 128) & (ids[..., 2] < 128)
        assert body.sum() > 0.02 * W * H and not ((ids[..., 1] > 128) & (ids[..., 0] < 128)).any()
        renderer.set_profile(load_profile("hammer"))
        assert renderer.skinned is None                              # the mannequin again
    finally:
        renderer.set_avatar(None)


def test_a_loaded_avatar_without_normals_or_with_a_broken_texture(tmp_path):
    """glTF leaves normals to the client: computed, facing out; a texture that is not an image is
    one line naming the file and the mesh node, not a traceback."""
    pytest.importorskip("toolpuppet.app.avatars.avatar", reason="the avatar loader (app/avatars) is not here")
    from dataclasses import replace

    from toolpuppet.app.avatars.avatar import load_avatar
    from toolpuppet.app.avatars.make_test import write_test_avatars
    from toolpuppet.app.viewer.skinned import avatar_skinned
    from toolpuppet.core.errors import ConfigError

    av = load_avatar(write_test_avatars(tmp_path, kinds=("vrm1",))["vrm1"])
    given = avatar_skinned(av).mesh.normals
    bare = avatar_skinned(replace(av, meshes=tuple(replace(m, normals=None) for m in av.meshes))).mesh.normals
    np.testing.assert_allclose(np.linalg.norm(bare, axis=1), 1.0, atol=1e-9)
    assert np.median(np.sum(bare * given, axis=1)) > 0.9             # the same way out as the file's own
    broken = replace(av, meshes=tuple(replace(m, texture=b"not a png") for m in av.meshes))
    with pytest.raises(ConfigError, match=r"test_vrm1\.vrm.*nodes\[\d+\]\.mesh.*cannot be decoded"):
        avatar_skinned(broken)


def test_material_alpha_sides_and_mtoon_shade_are_read(tmp_path):
    """A VRM's material: MASK with its cutoff, two-sided, MToon's shadeColorFactor (VRM 1.0) or
    _ShadeColor (VRM 0.x, sRGB) reach the parts the viewer draws."""
    pytest.importorskip("toolpuppet.app.avatars.avatar", reason="the avatar loader (app/avatars) is not here")
    from toolpuppet.app.avatars.avatar import load_avatar
    from toolpuppet.app.avatars.make_test import avatar_document
    from toolpuppet.app.viewer.skinned import MASK, avatar_skinned

    for kind in ("vrm1", "vrm0"):
        doc = avatar_document(kind)
        mat = doc.materials[0]
        mat.alphaMode, mat.alphaCutoff, mat.doubleSided = "MASK", 0.3, True
        if kind == "vrm1":
            mat.extensions = {"VRMC_materials_mtoon": {"specVersion": "1.0", "shadeColorFactor": [0.2, 0.1, 0.4]}}
            doc.extensionsUsed.append("VRMC_materials_mtoon")
        else:
            doc.extensions["VRM"]["materialProperties"][0]["vectorProperties"] = {"_ShadeColor": [0.5, 0.5, 0.5, 1.0]}
        path = tmp_path / f"{kind}.vrm"
        path.write_bytes(b"".join(doc.save_to_bytes()))
        (part,) = set(avatar_skinned(load_avatar(path)).mesh.parts)
        assert part.alpha_mode == MASK and part.cutoff == pytest.approx(0.3) and part.double_sided
        want = (0.2, 0.1, 0.4) if kind == "vrm1" else (0.21404,) * 3       # sRGB 0.5 in linear
        np.testing.assert_allclose(part.shade, want, atol=1e-4)
