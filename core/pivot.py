"""The back foot's pivot: a swing's finish turns the pelvis further than planted feet allow, so the
foot on the side the pelvis turns away from rises onto its toes and turns about them, its heel
lifting, while the weight goes to the lead leg, as a golfer's or a batter's back foot does.

A pure function of the pelvis's rotation (no state: live and batch make the same feet). With ψ the
pelvis's yaw, e = |ψ| − `free` the turn beyond what the planted feet allow, and the back foot the
right one for ψ > 0 (turning left), the left one for ψ < 0:

* s = e²/(2w) for 0 < e < w, e − w/2 beyond (w = `ramp`): s starts with zero rate, so entering
  and leaving the pivot are smooth;
* the heel is up by u = 1 − exp(−s / `heel_rate`) of the way: the foot pitches about its toe tip
  by u·`heel_lift` and rolls onto its inside edge by u·`roll`;
* the foot turns with the pelvis by s·u about the vertical through its toe tip: once the heel is
  up (a foot flat on the ground does not turn);
* the lead leg bends its knee toward `lead_follow` (core.legs' knee_follows_foot) as u grows, so
  more of its turn goes into the hip, less into the ankle;
* the weight goes onto the lead leg as u grows: the back leg's share of holding the pelvis up
  (core.legs' `load`) falls from a half to `back_load`, so an unloaded back leg reaches its toe from
  where the lead leg holds the hip and straightens as a golfer's does at the finish;
* the lead knee, flexed, turns about its long axis too: its share of the turn below the hip grows
  to `KNEE_TWIST`, the knee's axial range over its and the ankle's (core.skeleton), so the lead
  leg's turn spreads over hip, knee and ankle within each one's range.

The toe tip (the sole's front edge, core.balance.sole_offsets) is the contact point that stays
down: its position never changes, and the quality metric's skate and support measure it there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .legs import LegShares
from .rotations import c_matmul, c_matvec
from .skeleton import JOINT_RANGES_DEG

KNEE_TWIST = JOINT_RANGES_DEG["l_knee"][2][1] / (JOINT_RANGES_DEG["l_knee"][2][1] + JOINT_RANGES_DEG["l_ankle"][2][1])


@dataclass(frozen=True)
class PivotParams:
    free: float = math.radians(40.0)       # pelvis turn the planted feet allow before the back foot pivots
    ramp: float = 0.30                     # rad over which the foot's turn rate grows to the pelvis's
    heel_lift: float = math.radians(55.0)  # the heel's pitch at full lift (the ankle's plantar range)
    heel_rate: float = 0.20                # rad of s at which the heel is 63 % up
    roll: float = math.radians(25.0)       # the roll onto the inside edge at full lift
    lead_follow: float = 0.6               # the lead leg's knee_follows_foot at full lift
    back_load: float = 0.0                 # the back leg's share of the pelvis's height at full lift


class FootPivot:
    """The pivot of one stance: the feet's planted yaws and the toe tip's offset from the ankle in
    the foot's frame."""

    def __init__(self, params: PivotParams, foot_yaw, tip_offset) -> None:
        self.p = params
        self._cos2_free = math.cos(params.free) ** 2
        self.foot_yaw = tuple(float(y) for y in foot_yaw)
        self.tip = tuple(float(c) for c in tip_offset)

    def turn(self, xp, excess):
        """(s, u): the pivot's progress s (rad, ≥ 0) and how far the heel is up (0..1) for the
        pelvis turn `excess` beyond `free` (rad, > 0)."""
        p = self.p
        s = xp.where(excess < p.ramp, excess * excess / (2.0 * p.ramp), excess - 0.5 * p.ramp)
        return s, 1.0 - xp.exp(-s / p.heel_rate)

    def foot(self, xp, k: int, ankle, turn, up):
        """Ankle (3) and foot rotation (9) of foot k (0 left, 1 right), planted flat with its ankle
        at `ankle`, turned by `turn` (rad, about +z) and its heel `up` (0..1) of the way: pitched by
        up · `heel_lift` and rolled onto its inside edge by up · `roll`, about its toe tip, which
        stays where it is planted."""
        p, y0 = self.p, self.foot_yaw[k]
        cy, sy = xp.cos(y0 + turn), xp.sin(y0 + turn)
        cp, sp = xp.cos(p.heel_lift * up), xp.sin(p.heel_lift * up)
        roll = (p.roll if k == 0 else -p.roll) * up        # the inside edge: +y for the right foot
        cr, sr = xp.cos(roll), xp.sin(roll)
        pitch_roll = (cp, sp * sr, sp * cr, 0.0, cr, -sr, -sp, cp * sr, cp * cr)     # Ry(θ) Rx(φ)
        rot = c_matmul((cy, -sy, 0.0, sy, cy, 0.0, 0.0, 0.0, 1.0), pitch_roll)
        ax, ay, az = ankle
        tx, ty, tz = self.tip
        c0, s0 = math.cos(y0), math.sin(y0)
        ox, oy, oz = c_matvec(rot, self.tip)
        return (ax + c0 * tx - s0 * ty - ox, ay + s0 * tx + c0 * ty - oy, az + tz - oz), rot

    def feet(self, xp, pelvis_rot, ankles, foot_rot, follow: float):
        """The planted ankles ((3), (3)) and foot rotations ((9), (9)), with the back foot pivoted
        for the pelvis's rotation (9), and the legs' shares (core.legs.LegShares), or None where
        no foot pivots: `follow` (the solver's knee_follows_foot), the lead leg's moving toward
        `lead_follow`, the back leg's load from a half toward `back_load` and the lead knee's twist
        from 0 toward KNEE_TWIST as the back heel lifts. Floats for one frame, arrays for N (a foot
        keeps its planted values exactly on the frames it does not pivot)."""
        fx, fy = pelvis_rot[0], pelvis_rot[3]
        if isinstance(fx, float) and fx > 0.0 and fx * fx > self._cos2_free * (fx * fx + fy * fy):
            return ankles, foot_rot, None        # one frame within `free` (the live frame's usual case)
        yaw = xp.atan2(fy, fx)
        ankles, foot_rot = list(ankles), list(foot_rot)
        shares, load, twist = [follow, follow], [0.5, 0.5], [0.0, 0.0]
        pivots = False
        for k, sign in ((1, 1.0), (0, -1.0)):
            e = sign * yaw - self.p.free
            if isinstance(e, float):
                if e <= 0.0:
                    continue
                s, up = self.turn(xp, e)
                ankles[k], foot_rot[k] = self.foot(xp, k, ankles[k], sign * s * up, up)
            else:
                on = e > 0.0
                if not on.any():
                    continue
                s, up = self.turn(xp, xp.maximum(e, 0.0))
                up = xp.where(on, up, 0.0)
                a, r = self.foot(xp, k, ankles[k], sign * s * up, up)
                ankles[k] = tuple(xp.where(on, n, h) for n, h in zip(a, ankles[k]))
                foot_rot[k] = tuple(xp.where(on, n, h) for n, h in zip(r, foot_rot[k]))
            shares[1 - k] = shares[1 - k] + (self.p.lead_follow - follow) * up   # up is 0 where k is planted
            load[k] = load[k] + (self.p.back_load - 0.5) * up
            load[1 - k] = 1.0 - load[k]
            twist[1 - k] = twist[1 - k] + KNEE_TWIST * up
            pivots = True
        return ankles, foot_rot, (LegShares(tuple(shares), tuple(load), tuple(twist)) if pivots else None)
