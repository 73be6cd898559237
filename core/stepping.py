"""Stepping: a foot lifts, moves on a short arc and replants where the posture asks for more pelvis
travel than planted feet allow, or the centre of mass would leave the support polygon.

State is passed in and out (`FeetState`), one frame at a time on Python floats, so the live loop
and a batch (the same loop over its frames) make the same steps. Per frame, with the hips where the
posture puts them and c the centre of mass's stand-in (the hip midpoint drawn toward the hands by
the arms' share of the body's mass, `ARMS`):

* The weight stays over the feet: the hips are shifted (a critically damped spring of half-life
  `shift_halflife` on the shift, so they never jump) by what c needs to stay `margin` inside the
  support (the band between the two feet's centres, a foot's half length to either side) — or,
  while a foot is off the ground, to stand over the other foot's centre.
* A step is needed when a leg would have to lower the pelvis by more than `slack` to keep its
  ankle (h the hip → ankle horizontal distance, v the hip's height over it, L the legs' allowed
  length: v − √(L² − h²) > slack), or when c is asked to go beyond that band. The over-extended
  leg's foot steps, else the one on the side c leaves toward; it steps to where the stance would
  put it under the hips (its home + the hips' travel), at most `max_stride` away.
* A step: the weight moves over the other foot; once there (within 1 cm, or after `duration`), the
  foot lifts (the ankle rises `lift` on a half-sine over `duration`, its horizontal travel eased in
  the middle of it, so it leaves and lands vertically: no skate) and replants. A planted foot never
  moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .blend import spring_step

# both arms' share of the body's mass (upper arm, forearm, hand: 0.0271 + 0.0162 + 0.0061 each;
# de Leva 1996, as core.metrics)
ARMS = 2 * (0.0271 + 0.0162 + 0.0061)


@dataclass(frozen=True)
class SteppingParams:
    duration: float = 0.4         # s the swing takes, lift-off to replant
    lift: float = 0.05            # m the ankle rises mid-swing
    slack: float = 0.02           # m a leg may lower the pelvis beyond the posture's before it steps
    margin: float = 0.03          # m the centre of mass keeps inside the support's edge
    max_stride: float = 0.5       # m a foot moves in one step
    shift_halflife: float = 0.06  # s of the weight shift's spring
    foot_ahead: float = 0.06      # m the foot's centre lies ahead of its ankle


@dataclass
class FeetState:
    """Both ankles ((x, y, z) left, right), the hips' weight shift and its rate ((x, y) each), and
    the step under way: None, ("shift", foot, goal, elapsed) or ("swing", foot, start, goal, elapsed)."""

    ankles: list
    shift: list
    rate: list
    step: tuple | None = None
    steps: int = 0


def _smooth(u: float) -> float:
    u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
    return u * u * (3.0 - 2.0 * u)


class Stepper:
    """Steps for one stance: the profile's home ankles, the hips' rest midpoint, the legs' reach and
    the foot's length."""

    def __init__(self, params: SteppingParams, home, hip_rest_mid, reach: float, foot_length: float) -> None:
        self.p = params
        self.home = [tuple(float(c) for c in a) for a in home]
        self.hip_rest = tuple(float(c) for c in hip_rest_mid)
        self.reach = float(reach)
        self.half_foot = 0.5 * float(foot_length)
        self._y = 2.0 * math.log(2.0) / params.shift_halflife

    def start(self) -> FeetState:
        return FeetState([tuple(a) for a in self.home], [0.0, 0.0], [0.0, 0.0])

    def _over(self, hip, ank) -> float:
        """How far the pelvis must drop below `hip` for the leg to keep `ank` (m, ≤ 0: none)."""
        dx, dy = hip[0] - ank[0], hip[1] - ank[1]
        h2 = min(dx * dx + dy * dy, self.reach * self.reach)
        return hip[2] - ank[2] - math.sqrt(self.reach * self.reach - h2)

    def _inside(self, c, ankles):
        """The point of the support band `margin` inside its edge nearest to c, how far c is from
        it, and the foot on c's side."""
        f, m = self.p.foot_ahead, self.p.margin
        (ax, ay, _), (bx, by, _) = ankles
        ax, bx = ax + f, bx + f
        ux, uy = bx - ax, by - ay
        n = math.hypot(ux, uy) or 1.0
        ux, uy = ux / n, uy / n
        s = (c[0] - ax) * ux + (c[1] - ay) * uy           # along the line from the left foot's centre
        o = -(c[0] - ax) * uy + (c[1] - ay) * ux          # across it
        lo, hi = min(m, 0.5 * n), max(n - m, 0.5 * n)
        sc = lo if s < lo else (hi if s > hi else s)
        w = self.half_foot - m
        oc = -w if o < -w else (w if o > w else o)
        px, py = ax + sc * ux - oc * uy, ay + sc * uy + oc * ux
        return (px, py), math.hypot(c[0] - px, c[1] - py), (0 if s < 0.5 * n else 1)

    def advance(self, st: FeetState, hips, dt: float, hands=None):
        """One frame: the hips (left, right: (x, y, z) each) where the posture puts them and the
        hands' midpoint (x, y), if any. Returns the ankles ((3), (3)), the hips' shift (dx, dy) and
        whether each foot is planted; `st` is updated."""
        p, a = self.p, (ARMS if hands is not None else 0.0)
        mid = (0.5 * (hips[0][0] + hips[1][0]), 0.5 * (hips[0][1] + hips[1][1]))
        hx, hy = hands if hands is not None else mid
        c = (mid[0] + a * (hx - mid[0]), mid[1] + a * (hy - mid[1]))
        if st.step is None:
            over = [self._over(h, k) for h, k in zip(hips, st.ankles)]
            _, out, side = self._inside(c, st.ankles)
            foot = (0 if over[0] >= over[1] else 1) if max(over) > p.slack else (side if out > 1e-9 else None)
            if foot is not None:
                home, start = self.home[foot], st.ankles[foot]
                gx = home[0] + mid[0] - self.hip_rest[0] - start[0]
                gy = home[1] + mid[1] - self.hip_rest[1] - start[1]
                d = math.hypot(gx, gy)
                if d > 0.02:
                    k = min(1.0, p.max_stride / d)
                    st.step = ("shift", foot, (start[0] + k * gx, start[1] + k * gy, start[2]), 0.0)
                    st.steps += 1
        # where the weight goes: over the stance foot during a step, else inside the support
        if st.step is None:
            want, _, _ = self._inside(c, st.ankles)
        else:
            stance = st.ankles[1 - st.step[1]]
            want = (stance[0] + p.foot_ahead, stance[1])
        goal = ((want[0] - c[0]) / (1.0 - a), (want[1] - c[1]) / (1.0 - a))   # the hips' shift for it
        spring_step(st.shift, st.rate, goal, dt, self._y)
        planted = (True, True)
        if st.step is not None and st.step[0] == "shift":
            _, foot, target, el = st.step
            el += dt
            there = math.hypot(st.shift[0] - goal[0], st.shift[1] - goal[1]) < 0.01
            st.step = ("swing", foot, st.ankles[foot], target, 0.0) if there or el >= p.duration else ("shift", foot, target, el)
        elif st.step is not None:
            _, foot, start, target, el = st.step
            el += dt
            u = min(el / p.duration, 1.0)
            s = _smooth((u - 0.2) / 0.6)                  # horizontal travel only while well up
            st.ankles[foot] = (start[0] + s * (target[0] - start[0]), start[1] + s * (target[1] - start[1]),
                               start[2] + p.lift * math.sin(math.pi * u))
            planted = (foot != 0 or u >= 1.0, foot != 1 or u >= 1.0)
            st.step = None if u >= 1.0 else ("swing", foot, start, target, el)
        return st.ankles[0], st.ankles[1], (st.shift[0], st.shift[1]), planted
