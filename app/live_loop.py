"""The render loop's per-frame work: ring buffer → One Euro filter → Animator, never blocking.

Each frame, in one fixed order so the hands never lag the tool:

 1. take every sample the driver thread pushed since the last frame (`RingBuffer.read_new_arrays`)
    and run each valid one through the source's One Euro filter at its own receive time;
 2. the frame's tool pose: the filtered poses interpolated at `now − delay` (smooth at any source
    rate), optionally predicted ahead from the last filtered velocity (capped at 30 ms: further
    makes it jitter); held at the newest filtered pose otherwise, never extrapolated blindly;
 3. tracking health: no valid sample for `loss_timeout_s` (or the driver disconnected) is a loss —
    the pose coasts to a stop over ~0.1 s and holds; when samples return it eases back to the
    live pose over `ease_s` (smoothstep), no snap;
 4. `Animator.animate` on that one pose (and the IK-only ghost on the same pose); the tool is drawn
    at exactly the pose the animator used (BodyPose.tool_pos / tool_quat).

`LiveFrame` carries the poses and what the HUD shows; `frame_drawn(frame)` records end-to-end
latency: from the receive time of the tool pose the frame shows (the interpolation time, or the
newest sample's when held or predicted) to the moment it was drawn.
"""

from __future__ import annotations

import gc
import math
import time
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from toolpuppet.core.filters import OneEuroParams, OneEuroPose
from toolpuppet.core.rotations import quat_from_rotvec, quat_mul, quat_slerp, quat_to_rotvec, quat_conj
from toolpuppet.drivers.ring import RingBuffer
from toolpuppet.drivers.uri import open_source

# One Euro parameters per source scheme: (position, rotation). Position β is per m/s, rotation β per
# rad/s; min_cutoff in Hz. IMUs are clean in rotation; cameras are noisier and slower.
SOURCE_FILTERS: dict[str, tuple[OneEuroParams, OneEuroParams]] = {
    "sim": (OneEuroParams(1.0, 4.0, 1.0), OneEuroParams(1.0, 0.8, 1.0)),
    "serial": (OneEuroParams(1.5, 4.0, 1.0), OneEuroParams(1.5, 0.8, 1.0)),
    "can": (OneEuroParams(2.0, 4.0, 1.0), OneEuroParams(2.0, 1.0, 1.0)),
    "oak": (OneEuroParams(0.8, 6.0, 1.0), OneEuroParams(0.8, 1.5, 1.0)),
    "csv": (OneEuroParams(2.0, 4.0, 1.0), OneEuroParams(2.0, 1.0, 1.0)),
    "replay": (OneEuroParams(1.5, 4.0, 1.0), OneEuroParams(1.5, 0.8, 1.0)),
}
DEFAULT_FILTER = SOURCE_FILTERS["serial"]
MAX_PREDICT_S = 0.030


def _smoothstep(u: float) -> float:
    u = min(max(u, 0.0), 1.0)
    return u * u * (3.0 - 2.0 * u)


def live_ghost(profile, iterations: int = 3, tol: float = 2e-3):
    """The IK-only baseline for a live loop: warm-started from its previous frame.

    Offline, `IKOnlyAnimator` starts every frame from the rest pose and iterates 60 times (~2 ms per
    iteration here); live, the ghost continues from its last solution: one iteration per frame, and
    up to `iterations` in all only while a hand is still more than `tol` from its grip (a sudden
    move). Over the profiles' motions that is within ~2 mm of three iterations every frame (median
    joint difference; hands within 2.3 mm of their grips at worst, median < 0.1 mm), at ~40 % of
    the cost.
    """
    from toolpuppet.core import IKOnlyAnimator

    class LiveIKGhost(IKOnlyAnimator):
        _prev = None

        def rest_state(self, n):
            if self._prev is not None and n == 1:
                root, local, q = self._prev
                return root.copy(), local.copy(), {s: v.copy() for s, v in q.items()}
            return super().rest_state(n)

        def _solve(self, tool_pos, tool_quat, t, iterations, **kw):
            self.iterations = iterations
            pose = super().animate(tool_pos, tool_quat, t, **kw)
            self._prev = (pose.positions[-1:, 0].copy(), pose.local_matrices[-1:].copy(),
                          {s: v[-1:].copy() for s, v in pose.arm_q.items()})
            return pose

        def animate(self, tool_pos, tool_quat, t, **kw):
            if self._prev is None or np.shape(tool_pos)[0] != 1:
                return self._solve(tool_pos, tool_quat, t, 60, **kw)
            pose = self._solve(tool_pos, tool_quat, t, 1, **kw)
            if self.max_iterations > 1 and max(float(np.max(e)) for e in pose.hand_pos_err.values()) > self.tol:
                pose = self._solve(tool_pos, tool_quat, t, self.max_iterations - 1, **kw)
            return pose

        def reset(self):
            self._prev = None

    g = LiveIKGhost(profile, iterations=iterations)
    g.max_iterations, g.tol = iterations, tol
    return g


class HoldEase:
    """Tracking loss and return without snaps (pure: times are passed in, seconds).

    `update(t, live)` with `live = (pos, quat)` or None (no tracking) returns the pose to animate and
    the state: "live", "easing" (blending from the held pose back to live), "lost" (holding).
    On loss the last output keeps its velocity decaying with time constant `coast_tau` (it glides to
    a stop rather than freezing mid-motion); on return the output blends from the held pose to the
    live one over `ease_s` with a smoothstep weight.
    """

    def __init__(self, ease_s: float = 0.35, coast_tau: float = 0.04) -> None:
        self.ease_s, self.coast_tau = ease_s, coast_tau
        self.state = "live"
        self._out: tuple[np.ndarray, np.ndarray] | None = None
        self._vel = (np.zeros(3), np.zeros(3))        # linear m/s, angular rad/s (world)
        self._t: float | None = None
        self._from: tuple[np.ndarray, np.ndarray] | None = None
        self._t_back = 0.0

    def update(self, t: float, live):
        dt = 0.0 if self._t is None else max(0.0, t - self._t)
        self._t = t
        prev = self._out
        if live is None:
            if prev is None:
                return None, "lost"
            if self.state != "lost":
                self.state = "lost"
            v, w = self._vel
            decay = math.exp(-dt / self.coast_tau) if self.coast_tau > 0 else 0.0
            # Integrate the decaying velocity over dt: ∫ v e^{-s/τ} ds = v τ (1 − e^{−dt/τ}).
            k = self.coast_tau * (1.0 - decay)
            pos = prev[0] + v * k
            quat = quat_mul(quat_from_rotvec(w * k), prev[1])
            self._vel = (v * decay, w * decay)
            self._out = (pos, quat)
            return self._out, "lost"
        lp, lq = np.asarray(live[0], float), np.asarray(live[1], float)
        if self.state == "lost":
            self.state, self._from, self._t_back = "easing", prev, t
        if self.state == "easing":
            u = _smoothstep((t - self._t_back) / self.ease_s) if self.ease_s > 0 else 1.0
            fp, fq = self._from
            out = (fp + (lp - fp) * u, quat_slerp(fq, lq, u))
            if u >= 1.0:
                self.state = "live"
        else:
            out = (lp, lq)
        if prev is not None and dt > 0:
            self._vel = ((out[0] - prev[0]) / dt, quat_to_rotvec(quat_mul(out[1], quat_conj(prev[1]))) / dt)
        self._out = (out[0].copy(), out[1].copy())
        return self._out, self.state


@dataclass
class LiveFrame:
    pose: object                      # core BodyPose (one frame)
    ghost: object | None
    t: float                          # seconds since the loop started
    tracking: str                     # "live", "easing", "lost", "waiting"
    t_effective_ns: int               # receive time of the tool pose shown
    core_s: float                     # filter + animate time for this frame
    status_line: str = ""
    drawn_ns: int = 0
    read_ns: int = 0                  # when the frame read the ring buffer (its sample age: read − effective)


@dataclass
class LoopStats:
    latency_s: deque = field(default_factory=lambda: deque(maxlen=600))
    frame_dt_s: deque = field(default_factory=lambda: deque(maxlen=120))
    core_s: deque = field(default_factory=lambda: deque(maxlen=120))
    draw_s: deque = field(default_factory=lambda: deque(maxlen=120))

    @staticmethod
    def pct(d, q) -> float:
        return float(np.percentile(np.asarray(d), q)) if len(d) else math.nan

    @property
    def fps(self) -> float:
        return 1.0 / float(np.mean(self.frame_dt_s)) if len(self.frame_dt_s) else 0.0


class LiveLoop:
    """A source driving the avatar, one `step()` per displayed frame (see the module docstring)."""

    def __init__(self, source, tool: str, *, ghost: bool = True, delay_ms: float = 10.0,
                 predict_ms: float = 0.0, filter_params=None, loss_timeout_s: float = 0.25,
                 trail_s: float = 1.5, history: int = 240, clock=time.monotonic_ns, avatar=None) -> None:
        from .profiles import load_profile
        self.clock = clock
        self.tool = tool
        self.avatar = avatar            # the --avatar file as given (a take records it)
        self.profile = load_profile(tool, avatar=avatar)
        self.driver = open_source(source, profile=self.profile, io="process") if isinstance(source, str) else source
        scheme = getattr(self.driver, "scheme", "") or str(source).split(":", 1)[0]
        pos_p, rot_p = filter_params or SOURCE_FILTERS.get(scheme, DEFAULT_FILTER)
        self.filter = OneEuroPose(pos_p, rot_p)
        self.delay_s = delay_ms * 1e-3
        self.predict_s = min(max(predict_ms * 1e-3, 0.0), MAX_PREDICT_S)
        self.loss_timeout_s = loss_timeout_s
        self.hold = HoldEase()
        self.ring = RingBuffer(4096)
        from toolpuppet.core import Animator
        self.animator = Animator(self.profile)
        self.ghost_animator = live_ghost(self.profile)
        self.ghost_enabled = ghost
        self._hist: deque = deque(maxlen=64)       # filtered (t_ns, pos, quat)
        self.trail: deque = deque(maxlen=max(2, int(trail_s * 60)))
        self.params: dict[str, deque] = {}
        self.history = history
        self.stats = LoopStats()
        self._t0_ns: int | None = None
        self._last_step_ns: int | None = None
        self.frames = 0
        self.started = False

    # --- life cycle ---------------------------------------------------------------------------
    def start(self) -> None:
        self.driver.start(self.ring)
        self.started = True
        # what is alive now (modules, profile, animator) leaves the cyclic GC's full collections,
        # which otherwise traverse it inside a frame (~2-3 ms: the one-frame benchmark's maximum)
        gc.freeze()
        self._t0_ns = self.clock()

    def close(self) -> None:
        self.driver.close()
        self.started = False

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def wait_first_sample(self, timeout_s: float = 2.0) -> bool:
        """Block (startup only, never per frame) until the source delivered a sample."""
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.ring.written:
                return True
            time.sleep(0.002)
        return False

    # --- per frame ------------------------------------------------------------------------------
    def _ingest(self) -> None:
        a = self.ring.read_new_arrays()
        for k in np.flatnonzero(a["valid"]):
            t_ns = int(a["host_time_ns"][k])
            p, q = self.filter(a["position"][k], a["orientation"][k], t_ns * 1e-9)
            self._hist.append((t_ns, p, q))

    def _pose_at(self, t_ns: int):
        """Filtered pose at host time t_ns and the receive time it represents: t_ns between two
        samples, the newest sample's when held or predicted past it (a prediction shows no newer
        data, so it does not count as less latency)."""
        h = self._hist
        if not h:
            return None, 0
        t_new, p_new, q_new = h[-1]
        if t_ns >= t_new:
            if self.predict_s > 0 and len(h) >= 2:
                t_prev, p_prev, q_prev = h[-2]
                span = (t_new - t_prev) * 1e-9
                ahead = min((t_ns - t_new) * 1e-9, self.predict_s)
                if span > 0:
                    v = (p_new - p_prev) / span
                    w = quat_to_rotvec(quat_mul(q_new, quat_conj(q_prev))) / span
                    return (p_new + v * ahead, quat_mul(quat_from_rotvec(w * ahead), q_new)), t_new
            return (p_new, q_new), t_new
        for j in range(len(h) - 1, 0, -1):
            ta, pa, qa = h[j - 1]
            tb, pb, qb = h[j]
            if ta <= t_ns <= tb:
                u = 0.0 if tb == ta else (t_ns - ta) / (tb - ta)
                return (pa + (pb - pa) * u, quat_slerp(qa, qb, u)), t_ns
        t_old, p_old, q_old = h[0]
        return (p_old, q_old), t_old

    def step(self, now_ns: int | None = None, *, ghost: bool | None = None) -> LiveFrame | None:
        """The frame for `now_ns` (default: now). None until the first sample arrived.

        `ghost=False` leaves the IK-only ghost out of the frame (`solve_ghost` adds it later: the
        viewer solves it after the frame is drawn, off the sample → frame path); default: the ghost
        when `ghost_enabled`.
        """
        c0 = time.perf_counter()
        with_ghost = self.ghost_enabled if ghost is None else ghost
        now_ns = self.clock() if now_ns is None else now_ns
        if self._t0_ns is None:
            self._t0_ns = now_ns
        if self._last_step_ns is not None:
            self.stats.frame_dt_s.append(max(1e-6, (now_ns - self._last_step_ns) * 1e-9))
        self._last_step_ns = now_ns
        self._ingest()
        live, t_eff = self._pose_at(now_ns - int((self.delay_s - self.predict_s) * 1e9))
        newest = self._hist[-1][0] if self._hist else None
        st = self.driver.status() if self.started else None
        lost = (newest is None or (now_ns - newest) * 1e-9 > self.loss_timeout_s
                or (st is not None and st.state == "disconnected"))
        t = (now_ns - self._t0_ns) * 1e-9
        out, state = self.hold.update(t, None if lost else live)
        if out is None:
            return None
        if state == "lost":
            t_eff = newest if newest is not None else now_ns
        pos, quat = out
        pose = self.animator.animate(pos[None], quat[None], np.array([t]))
        ghost = self.ghost_animator.animate(pos[None], quat[None], np.array([t])) if with_ghost else None
        self.trail.append(pose.contact[0].copy())
        for name, v in list(pose.blend.items()) + [(f"posture {k}", v) for k, v in pose.posture.items()]:
            self.params.setdefault(name, deque(maxlen=self.history)).append(float(np.ravel(v)[-1]))
        core = time.perf_counter() - c0
        self.stats.core_s.append(core)
        self.frames += 1
        status = st.line() if st is not None else ""
        note = self.animator.posture_note()
        if note:
            status += f" | {note}"
        return LiveFrame(pose, ghost, t, state, int(t_eff), core, status, read_ns=now_ns)

    def solve_ghost(self, frame: LiveFrame):
        """The IK-only ghost for `frame`'s tool pose (the pose the avatar was animated at); also set
        as `frame.ghost`."""
        p = frame.pose
        frame.ghost = self.ghost_animator.animate(p.tool_pos[-1:], p.tool_quat[-1:], np.array([frame.t]))
        return frame.ghost

    def frame_drawn(self, frame: LiveFrame, t_ns: int | None = None, draw_s: float | None = None) -> None:
        frame.drawn_ns = self.clock() if t_ns is None else t_ns
        if frame.tracking != "lost":
            self.stats.latency_s.append((frame.drawn_ns - frame.t_effective_ns) * 1e-9)
        if draw_s is not None:
            self.stats.draw_s.append(draw_s)
