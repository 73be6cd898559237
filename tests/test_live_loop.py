"""The live loop: hold/ease without snaps, loss detection, filtered poses, latency bookkeeping."""

import threading
import time

import numpy as np

from toolpuppet.app.live_loop import HoldEase, LiveLoop
from toolpuppet.core.rotations import quat_angle, quat_from_rotvec
from toolpuppet.drivers.base import Driver
from toolpuppet.drivers.sample import ToolSample


def test_hold_then_ease_back_without_snap():
    h = HoldEase(ease_s=0.3, coast_tau=0.04)
    dt = 1 / 60
    outs = []
    for k in range(200):
        t = k * dt
        p = np.array([0.5 + 0.5 * t, 0.0, 1.0])
        q = quat_from_rotvec(np.array([0.0, 0.0, 0.3 * t]))
        live = None if 60 <= k < 120 else (p + (np.array([0.3, 0, 0]) if k >= 120 else 0), q)   # lost 1 s, returns 30 cm away
        out, state = h.update(t, live)
        outs.append((out[0].copy(), out[1].copy(), state))
    pos = np.array([o[0] for o in outs])
    states = [o[2] for o in outs]
    assert states[70] == "lost" and states[125] == "easing" and states[-1] == "live"
    steps = np.linalg.norm(np.diff(pos, axis=0), axis=-1)
    gap = np.linalg.norm(np.array([0.5 + 0.5 * 120 * dt + 0.3, 0, 1]) - pos[119])       # 0.8 m at the return
    # Eased over 0.3 s (18 frames): at most smoothstep's peak slope 1.5 × gap / 18 per frame, no snap.
    assert steps.max() < 1.5 * (gap + 0.5 * 0.3) / 18 + 0.01 and steps.max() < 0.1   # live keeps moving 0.5 m/s
    assert np.linalg.norm(np.diff(pos[75:118], axis=0), axis=-1).max() < 2e-5     # coasted to a stop, held
    np.testing.assert_allclose(pos[-1], [0.5 + 0.5 * 199 * dt + 0.3, 0, 1], atol=1e-9)   # back on live
    rot_steps = np.degrees(quat_angle(np.array([o[1] for o in outs[1:]]), np.array([o[1] for o in outs[:-1]])))
    assert rot_steps.max() < 2.0


class BurstSource(Driver):
    """Samples at 100 Hz for `on_s`, then silence (a lost tracker), for the loop's loss handling."""

    scheme = "burst"

    def __init__(self, on_s=0.3):
        super().__init__("burst://")
        self.on_s = on_s

    def _run(self, stop: threading.Event) -> None:
        t0 = time.monotonic()
        k = 0
        while not stop.is_set() and time.monotonic() - t0 < self.on_s:
            p = np.array([0.4 + 0.001 * k, -0.2, 1.0])
            self._emit(ToolSample(p, np.array([0.0, 0.0, 0.0, 1.0]), True, k, k / 100, time.monotonic_ns(), self.name))
            k += 1
            stop.wait(0.01)
        stop.wait()


def test_loop_runs_detects_loss_and_closes_its_thread():
    loop = LiveLoop(BurstSource(0.3), "hammer", ghost=True, loss_timeout_s=0.1)
    with loop:
        assert loop.wait_first_sample(2.0)
        frames = []
        t_end = time.monotonic() + 0.7
        while time.monotonic() < t_end:
            f = loop.step()
            if f is not None:
                loop.frame_drawn(f)
                frames.append(f)
            time.sleep(1 / 60)
        assert loop.driver.running
    assert not loop.driver.running
    states = [f.tracking for f in frames]
    assert states[0] == "live" and states[-1] == "lost"
    # The tool is drawn where the animator put it: the pose the frame carries is the pose animated.
    f = frames[5]
    assert f.pose.tool_pos.shape == (1, 3) and np.isfinite(f.pose.positions).all()
    assert f.ghost is not None and f.ghost.hand_pos_err["right"][0] < 0.05
    lat = np.array(loop.stats.latency_s)
    assert len(lat) > 5 and lat.min() >= 0.0 and np.median(lat) < 0.25
    assert set(loop.params) >= {"Z"}


def test_interpolation_between_filtered_samples_is_smooth():
    loop = LiveLoop("sim://broom_sweep?noise=0&rot_noise=0&jitter=0", "broom", ghost=False, delay_ms=10.0)
    with loop:
        loop.wait_first_sample(2.0)
        time.sleep(0.1)
        pts = []
        for _ in range(30):
            f = loop.step()
            pts.append(f.pose.tool_pos[0].copy())
            time.sleep(1 / 60)
    d = np.linalg.norm(np.diff(np.array(pts), axis=0), axis=-1)
    assert d.max() < 0.06 and d.mean() > 1e-4        # moving, no jumps


def test_step_leaves_the_ghost_out_when_asked():
    """step(ghost=False) does not solve the IK-only ghost (the viewer solves it after the frame is
    drawn, off the sample → frame path); solve_ghost adds it; the default follows ghost_enabled."""
    loop = LiveLoop(BurstSource(2.0), "hammer", ghost=True)
    with loop:
        assert loop.wait_first_sample(2.0)
        time.sleep(0.05)
        f = loop.step(ghost=False)
        assert f.ghost is None
        assert loop.solve_ghost(f) is f.ghost and f.ghost is not None
        assert loop.step().ghost is not None


def test_prediction_does_not_count_as_less_latency():
    """Predicted past the newest sample, the pose moves on, but the receive time it represents
    (what the sample → frame latency is measured from) stays the newest sample's."""
    loop = LiveLoop(BurstSource(0.1), "hammer", ghost=False, delay_ms=0.0, predict_ms=20.0)
    q = np.array([0.0, 0.0, 0.0, 1.0])
    for k in range(3):
        loop._hist.append((k * 10_000_000, np.array([0.01 * k, 0.0, 1.0]), q))
    (pos, _), t_eff = loop._pose_at(20_000_000 + 15_000_000)
    assert t_eff == 20_000_000
    np.testing.assert_allclose(pos, [0.02 + 0.015, 0.0, 1.0], atol=1e-12)      # 1 m/s for 15 ms
    (pos, _), t_eff = loop._pose_at(15_000_000)                               # between samples
    assert t_eff == 15_000_000
    np.testing.assert_allclose(pos, [0.015, 0.0, 1.0], atol=1e-12)
