"""The OAK host chain through depthai 3's real host-run AprilTag and SpatialLocationCalculator nodes.

No device: every pipeline is `dai.Pipeline(False)`.
"""

import numpy as np
import pytest

dai = pytest.importorskip("depthai")

from toolpuppet.app.emulate_oak import run_oak_emulator  # noqa: E402
from toolpuppet.drivers.oak_emulator import EmulatorConfig, Occluder, OakEmulator  # noqa: E402
from toolpuppet.core.pnp import rotation_angle  # noqa: E402
from toolpuppet.drivers import tag36h11  # noqa: E402
from toolpuppet.drivers.oak_host import CameraFrame, FrameObservation, HostTagChain, Intrinsics  # noqa: E402
from toolpuppet.drivers.oak_pose import estimate_tag_pose  # noqa: E402


@pytest.fixture(scope="module")
def chain():
    with HostTagChain() as c:
        yield c


def golden_frame(k_rot=0):
    """Tag 7, upright, black square over pixels x 220..419, y 140..339 (pixel centres, OpenCV)."""
    img = np.full((400, 640), 200, np.uint8)
    img[115:365, 195:445] = tag36h11.tag_image(7, 250)      # 25 px cells, white border outside
    img = np.ascontiguousarray(np.rot90(img, k_rot)) if k_rot else img
    h, w = img.shape
    return CameraFrame(img, None, Intrinsics(400.0, 400.0, (w - 1) / 2, (h - 1) / 2, w, h), 11, 1.0, 0.5)


def test_code_table_from_installed_depthai():
    words = tag36h11.codes()
    assert len(words) == 587 and words[0] == 0xD7E00984B and words[-1] == 0xE8B772FE0
    assert tag36h11.hamming_min_distance(range(0, 587, 7)) >= 11


def test_golden_corner_order(chain):
    """depthai TL, TR, BR, BL are the upright tag's own corners, image top-left first, clockwise;
    with depthai's half-pixel convention removed they sit on the square's edges (x 219.5 …)."""
    obs = chain.process(golden_frame())
    assert [t.id for t in obs.tags] == [7]
    assert obs.seq == 11
    want = np.array([[219.5, 139.5], [419.5, 139.5], [419.5, 339.5], [219.5, 339.5]])
    np.testing.assert_allclose(obs.tags[0].corners, want, atol=0.05)


def test_corner_labels_turn_with_the_tag(chain):
    """Rotate the image 90° counter-clockwise (np.rot90): the tag's own top-left corner moves to
    the image's bottom-left and depthai's topLeft label follows it."""
    obs = chain.process(golden_frame(1))
    c = obs.tags[0].corners
    # rot90 maps (x, y) → (y, W-1-x) with W = 640
    want_tl = np.array([139.5, 639 - 219.5 + 0.0])
    assert np.linalg.norm(c[0] - want_tl) < 0.6
    assert c[0][1] > c[1][1]        # TR is above TL now


def test_every_rendered_id_decodes(chain):
    ids = [0, 1, 3, 42, 100, 255, 586]
    img = np.full((400, 640), 200, np.uint8)
    for i, tid in enumerate(ids):
        x = 10 + i * 88
        img[150:230, x:x + 80] = tag36h11.tag_image(tid, 80)
    intr = Intrinsics(400, 400, 319.5, 199.5, 640, 400)
    obs = chain.process(CameraFrame(img, None, intr, 0, 0.0))
    assert sorted(t.id for t in obs.tags) == ids


def test_spatial_location_is_the_depth_on_the_ray(chain):
    """SLC on a tilted plane: the median z of each ROI lies on the plane along the ROI-centre ray."""
    intr = Intrinsics(441.0, 441.0, 319.5, 199.5, 640, 400)
    u, v = np.meshgrid(np.arange(640.0), np.arange(400.0))
    x, y = (u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy
    n, d = np.array([0.3, -0.2, -1.0]), -1.5                 # plane n·X = d
    n, d = n / np.linalg.norm(n), d / np.linalg.norm([0.3, -0.2, -1.0])
    z = d / (n[0] * x + n[1] * y + n[2])
    depth = np.rint(z * 1000).astype(np.uint16)
    img = np.full((400, 640), 200, np.uint8)
    img[150:250, 270:370] = tag36h11.tag_image(5, 100)
    obs = chain.process(CameraFrame(img, depth, intr, 3, 0.0))
    assert len(obs.spatial) == 9
    for s in obs.spatial:
        r = s.ray(intr)
        assert s.z == pytest.approx(d / (n @ r), abs=0.0015)
        assert s.xyz_mm[0] / s.xyz_mm[2] == pytest.approx(r[0], abs=2 / 441)   # x right, y down
        assert s.xyz_mm[1] / s.xyz_mm[2] == pytest.approx(r[1], abs=2 / 441)


def test_emulated_rag_accuracy_at_1_5_m():
    """Must-show: ≤ 5 mm and ≤ 2° at ~1.5 m through the real host nodes; depth beats corners alone."""
    res = run_oak_emulator("rag_wipe", 1.0, fps=30)
    dist = np.array([np.linalg.norm(t.t_cam_tag) for t in res.truths])
    assert 1.35 < dist.min() and dist.max() < 1.65
    assert res.valid == res.frames == 30
    assert res.position_error_m.max() <= 0.005
    assert res.orientation_error_deg.max() <= 2.0
    assert np.median(res.position_error_m) < 0.7 * np.median(res.corners_only_position_error_m)
    assert np.sqrt(np.mean(res.position_error_m ** 2)) < np.sqrt(np.mean(res.corners_only_position_error_m ** 2))


def test_occlusion_and_dropped_frames_give_invalid_not_stale():
    cfg = EmulatorConfig(drop_prob=0.2, seed=3)
    emu = OakEmulator(cfg)
    # an occluder parked in front of the tag from t = 0.3 s to 0.6 s
    f0, tr = emu.render(0, 0.45)
    centre = cfg.R_world_cam() @ (tr.t_cam_tag * 0.7) + np.asarray(cfg.camera_eye)
    cfg.occluders = [Occluder(0.3, 0.6, centre, centre, radius=0.05)]
    res = run_oak_emulator("rag_wipe", 1.0, config=cfg)
    seqs = [s.seq for s in res.samples]
    assert len(seqs) < 30 and seqs == sorted(set(seqs))            # gaps, never repeats
    for s, tr in zip(res.samples, res.truths):
        if 0.3 <= tr.t <= 0.6:
            assert not s.valid, f"t={tr.t}: occluded tag gave a pose"
        else:
            assert s.valid
        assert s.device_time == pytest.approx(tr.t)
    assert any(not s.valid for s in res.samples)


def test_observation_json_round_trip_gives_same_pose(chain):
    emu = OakEmulator(EmulatorConfig())
    frame, _ = emu.render(5, 0.2, 100.0)
    obs = chain.process(frame, 123)
    back = FrameObservation.from_json(obs.to_json(), frame.intrinsics, 123)
    a, b = estimate_tag_pose(obs, 3, 0.12), estimate_tag_pose(back, 3, 0.12)
    assert np.linalg.norm(a.t - b.t) < 1e-6 and np.degrees(rotation_angle(a.R, b.R)) < 1e-4
    assert a.depth_points == 9
