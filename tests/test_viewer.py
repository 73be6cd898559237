"""Offscreen render tests (EGL): avatar region, hand on the grip, every tool drawn, a reference image,
the HUD headless. Flat id colours (render(id_mode=True)) tell body, hand and tool pixels apart."""

from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.profiles import load_profile, profile_names
from toolpuppet.core import Animator, MOTIONS
from toolpuppet.core.rotations import quat_rotate

moderngl = pytest.importorskip("moderngl")
from toolpuppet.app.viewer import SceneFrame, load_png, project, save_png  # noqa: E402

from viewer_helpers import H, W, renderer  # noqa: E402,F401  (the shared module fixture)

REF = Path(__file__).parent / "data" / "viewer_hammer_320x240.png"


def fixed_pose(tool: str, t_end: float = 0.6):
    p = load_profile(tool)
    t = np.arange(0.0, t_end, 1 / 60)
    pos, q = MOTIONS[p.motions[0]](t)
    return p, Animator(p).animate(pos, q, t)


def classify(img):
    r, g, b = (img[..., k] > 128 for k in range(3))
    return {"body": r & ~g & ~b, "hand": ~r & g & ~b, "tool": ~r & ~g & b}


def test_avatar_occupies_the_expected_region(renderer):
    p, pose = fixed_pose("hammer")
    renderer.set_profile(p)
    renderer.camera.reset()
    ids = classify(renderer.render_image(SceneFrame(pose), id_mode=True))
    ys, xs = np.nonzero(ids["body"])
    assert len(xs) > 0.03 * W * H
    P = pose.positions[-1]
    skel = pose.skeleton
    crown = P[skel.index("head")] + [0.0, 0.0, 0.225]              # the head ellipsoid's top
    soles = P[skel.indices(["l_ankle", "r_ankle", "l_toe", "r_toe"])] * [1.0, 1.0, 0.0]
    px, _ = project(renderer.view_projection(), np.vstack([P, [crown], soles]), W, H)
    # The body's pixels span the projected figure (crown to soles), give or take the limbs' radii.
    assert abs(ys.min() - px[-5, 1]) < 0.04 * H
    assert abs(ys.max() - px[-4:, 1].max()) < 0.04 * H
    assert px[:, 0].min() - 0.08 * W < xs.min() and xs.max() < px[:, 0].max() + 0.08 * W


@pytest.mark.parametrize("tool", profile_names())
def test_hand_and_grip_land_on_the_same_pixels(renderer, tool):
    p, pose = fixed_pose(tool)
    renderer.set_profile(p)
    renderer.camera.reset()
    vp = renderer.view_projection()
    skel = pose.skeleton
    ids = classify(renderer.render_image(SceneFrame(pose), id_mode=True))
    for side in p.hands:
        grip = pose.tool_pos[-1] + quat_rotate(pose.tool_quat[-1], p.grips[side].position)
        hand = pose.positions[-1, skel.index(("l_" if side == "left" else "r_") + "hand")]
        (gx, gy), (hx, hy) = project(vp, np.stack([grip, hand]), W, H)[0]
        assert np.hypot(gx - hx, gy - hy) < 1.0, f"{tool} {side}: hand {hx:.1f},{hy:.1f} vs grip {gx:.1f},{gy:.1f}"
        x, y = int(gx), int(gy)
        win = (slice(max(0, y - 4), y + 5), slice(max(0, x - 4), x + 5))
        # The hand's geometry (fingers, palm) or the handle it closes on is drawn where the grip projects.
        assert ids["hand"][win].any() or ids["tool"][win].any(), f"{tool} {side}: nothing drawn at the grip"
        assert ids["hand"][max(0, y - 10):y + 11, max(0, x - 10):x + 11].sum() >= 8, f"{tool} {side}: no hand at the grip"


@pytest.mark.parametrize("tool", profile_names())
def test_each_tool_model_is_drawn(renderer, tool):
    p, pose = fixed_pose(tool)
    renderer.set_profile(p)
    renderer.camera.reset()
    ids = classify(renderer.render_image(SceneFrame(pose), id_mode=True))
    ys, xs = np.nonzero(ids["tool"])
    assert len(xs) >= 25, f"{tool}: only {len(xs)} tool pixels"
    # The tool's pixels lie around the projection of its mesh's vertices.
    verts = pose.tool_pos[-1] + quat_rotate(pose.tool_quat[-1][None], renderer.tool_mesh.positions)
    px, _ = project(renderer.view_projection(), verts, W, H)
    lo, hi = px.min(axis=0) - 3, px.max(axis=0) + 3
    assert lo[0] <= xs.min() and xs.max() <= hi[0] and lo[1] <= ys.min() and ys.max() <= hi[1]


def test_fixed_pose_matches_the_reference_image(renderer, tmp_path):
    """Tolerance: mean |Δ| ≤ 3/255 per channel and ≤ 2 % of pixels off by more than 40/255 (covers
    rasterisation differences between Mesa versions and GPUs; a changed model or camera fails)."""
    p, pose = fixed_pose("hammer")
    renderer.set_profile(p)
    renderer.camera.reset()
    img = renderer.render_image(SceneFrame(pose, trail=pose.contact[-30:]))
    if not REF.exists():  # first run on a new model: write it (commit it after looking at it)
        save_png(REF, img)
        pytest.skip(f"wrote reference image {REF}")
    ref = load_png(REF)
    d = np.abs(img.astype(int) - ref.astype(int))
    save_png(tmp_path / "got.png", img)
    assert d.mean() <= 3.0, f"mean difference {d.mean():.2f}/255 (got {tmp_path / 'got.png'})"
    assert (d.max(axis=-1) > 40).mean() <= 0.02


def test_hud_shows_a_long_description_whole_on_a_few_lines_not_cut():
    """The HUD's description line: a profile's description wrapped at DESC_WIDTH characters on at
    most DESC_LINES lines (every shipped one whole), a longer one ending in an ellipsis, so the panel
    neither stretches over the scene nor cuts a word in half."""
    from toolpuppet.app.viewer.hud import DESC_LINES, DESC_WIDTH, description_lines

    for name in profile_names():
        desc = load_profile(name).description
        lines = description_lines(desc)
        assert all(len(line) <= DESC_WIDTH for line in lines) and len(lines) <= DESC_LINES, name
        assert " ".join(lines) == " ".join(desc.split()), name
    long = description_lines("word " * 100)
    assert len(long) == DESC_LINES and long[-1].endswith(" …") and all(len(x) <= DESC_WIDTH for x in long)
    assert description_lines("") == []


def test_hud_renders_headless(renderer):
    from toolpuppet.app.viewer.hud import ImGuiRenderer, draw_hud

    p, pose = fixed_pose("hammer")
    renderer.set_profile(p)
    renderer.camera.reset()
    plain = renderer.render_image(SceneFrame(pose))
    hud = ImGuiRenderer(renderer.ctx)
    try:
        def draw():
            hud.new_frame((W, H), (W, H), 1 / 60)
            draw_hud({"tool": "hammer", "fps": 60.0, "tracking": "live", "status": "sim://x: connected",
                      "params": {"Z": np.linspace(0, 1, 50)}})
            hud.render()
        renderer.render_image(SceneFrame(pose), hud=draw)     # ImGui sizes auto-fit windows on frame 1
        with_hud = renderer.render_image(SceneFrame(pose), hud=draw)
    finally:
        hud.release()
    panel = np.abs(with_hud[5:60, 5:120].astype(int) - plain[5:60, 5:120].astype(int)).sum(axis=-1)
    assert (panel > 30).mean() > 0.3          # a dark panel with text over the top-left corner
    assert np.array_equal(with_hud[-40:, -80:], plain[-40:, -80:])   # the rest untouched


def test_ghost_and_skeleton_change_the_image(renderer):
    from toolpuppet.core import IKOnlyAnimator
    p, pose = fixed_pose("drill")
    t = np.arange(0.0, 0.6, 1 / 60)
    pos, q = MOTIONS[p.motions[0]](t)
    ghost = IKOnlyAnimator(p).animate(pos[-1:], q[-1:], t[-1:])
    renderer.set_profile(p)
    renderer.camera.reset()
    base = renderer.render_image(SceneFrame(pose))
    g = renderer.render_image(SceneFrame(pose, ghost=ghost, ghost_index=-1))
    s = renderer.render_image(SceneFrame(pose, show_skeleton=True))
    assert (np.abs(g.astype(int) - base).sum(-1) > 20).sum() > 200
    assert (np.abs(s.astype(int) - base).sum(-1) > 20).sum() > 100


@pytest.mark.parametrize("tool", profile_names())
def test_work_surface_from_the_tool_kind(renderer, tool):
    from toolpuppet.app.viewer.scene import work_surface
    p = load_profile(tool)
    wall = work_surface(p.tool.kind, p.work_target)
    if p.tool.kind not in ("drill", "rag"):
        assert wall is None
        return
    t = np.asarray(p.work_target, float)
    assert np.allclose(wall[:, 0], wall[0, 0]) and 0.0 <= wall[0, 0] - t[0] < 0.01     # the plane through T
    n = np.cross(wall[1] - wall[0], wall[2] - wall[1])
    assert np.allclose(n / np.linalg.norm(n), [-1.0, 0.0, 0.0])     # counter-clockwise seen from −X
    assert wall[:, 1].min() < t[1] - 1.0 and wall[:, 1].max() > t[1] + 1.0
    assert wall[:, 2].min() == 0.0 and wall[:, 2].max() > t[2] + 0.8
    # Drawn, seen from the default view (on the person's side), in a light neutral colour.
    renderer.set_profile(p)
    renderer.camera.reset()
    _, pose = fixed_pose(tool)
    img = renderer.render_image(SceneFrame(pose)).astype(int)
    patch = t + [0.0, -0.6, 0.4]                       # bare wall to the right of and above T
    x, y = project(renderer.view_projection(), patch[None], W, H)[0][0]
    px = img[int(y), int(x)]
    assert abs(px[0] - px[2]) < 20 and px.min() > 150, px


@pytest.mark.parametrize("tool", profile_names())
def test_default_view_frames_the_whole_motion(renderer, tool):
    """At 1280×720's aspect every frame's tool (its mesh), contact point, T and figure project
    inside the image (the broom's head on the floor in front included)."""
    p = load_profile(tool)
    t = np.arange(0.0, 6.0, 1 / 15)
    pos, q = MOTIONS[p.motions[0]](t)
    pose = Animator(p).animate(pos, q, t)
    renderer.resize((1280, 720))
    try:
        renderer.set_profile(p)
        renderer._profile = None
        renderer.set_profile(p)            # fitted for this aspect
        renderer.camera.reset()
        vp = renderer.view_projection()
        verts = pose.tool_pos[:, None] + quat_rotate(pose.tool_quat[:, None], renderer.tool_mesh.positions[None])
        crown = pose.positions[:, pose.skeleton.index("head")] + [0.0, 0.0, 0.225]
        pts = np.vstack([verts.reshape(-1, 3), pose.contact, pose.positions.reshape(-1, 3), crown,
                         np.asarray(p.work_target, float)[None]])
        px, front = project(vp, pts, 1280, 720)
        assert front.all()
        assert px[:, 0].min() > 0 and px[:, 0].max() < 1280, tool
        assert px[:, 1].min() > 0 and px[:, 1].max() < 720, tool
    finally:
        renderer.resize((W, H))
        renderer._profile = None


def test_ghost_beside_the_avatar(renderer):
    from toolpuppet.core import IKOnlyAnimator
    from toolpuppet.app.viewer.app import KEYS_HELP
    from toolpuppet.app.viewer.scene import GHOST_BESIDE_M, ghost_offset_for
    p, pose = fixed_pose("drill")
    t = np.arange(0.0, 0.6, 1 / 60)
    pos, q = MOTIONS[p.motions[0]](t)
    ghost = IKOnlyAnimator(p).animate(pos[-1:], q[-1:], t[-1:])
    renderer.set_profile(p)
    renderer.fit_view(ghost_beside=True)
    off = ghost_offset_for(p.tool.kind)
    assert off[0] == off[2] == 0.0 and abs(off[1]) == GHOST_BESIDE_M
    # Away from the default view's eye: the avatar stays in front of it.
    assert np.sign(off[1]) != np.sign(renderer.camera.eye[1] - renderer.camera.target[1])
    base = renderer.render_image(SceneFrame(pose)).astype(int)
    over = renderer.render_image(SceneFrame(pose, ghost=ghost, ghost_index=-1)).astype(int)
    beside = renderer.render_image(SceneFrame(pose, ghost=ghost, ghost_index=-1, ghost_offset=off)).astype(int)
    # Over: the ghost's pixels lie on the avatar's; beside: they leave the avatar's pixels as drawn
    # without a ghost, and are seen where the shifted figure projects.
    pelvis = pose.positions[-1, pose.skeleton.index("pelvis")]
    gx, gy = project(renderer.view_projection(), (pelvis + off)[None], W, H)[0][0]
    win = (slice(int(gy) - 3, int(gy) + 4), slice(int(gx) - 3, int(gx) + 4))
    assert np.abs(beside[win] - base[win]).sum(-1).mean() > 20
    assert (np.abs(beside - base).sum(-1) > 20).sum() > 200
    assert not np.array_equal(beside, over)
    assert "B ghost beside/over" in KEYS_HELP
    renderer.fit_view()
