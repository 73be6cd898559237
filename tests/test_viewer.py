"""Offscreen render tests (EGL): avatar region, hand on the grip, every tool drawn, a reference image,
the HUD headless. Flat id colours (render(id_mode=True)) tell body, hand and tool pixels apart."""

from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.profiles import load_profile, profile_names
from toolpuppet.core import Animator, MOTIONS
from toolpuppet.core.rotations import quat_rotate

moderngl = pytest.importorskip("moderngl")
from toolpuppet.app.viewer import SceneFrame, SceneRenderer, load_png, project, save_png  # noqa: E402

W, H = 320, 240
REF = Path(__file__).parent / "data" / "viewer_hammer_320x240.png"


@pytest.fixture(scope="module")
def renderer():
    try:
        r = SceneRenderer.headless((W, H), samples=0)
    except Exception as e:  # no EGL / no Mesa
        pytest.skip(f"no offscreen EGL context: {e}")
    yield r
    r.release()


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
