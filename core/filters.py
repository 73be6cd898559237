"""Jitter filters for tracked poses: the One Euro filter (Casiez, Roussel & Vogel, CHI 2012).

A first-order low-pass whose cutoff rises with speed, so a still tool is smoothed hard (no jitter)
and a fast one is barely delayed (little lag). Per sample, with Δt the time since the previous one:

    α(f_c, Δt)  = r / (r + 1),   r = 2π f_c Δt            (smoothing factor of a 1st-order low-pass)
    ẋ_raw       = (x − x̂_prev) / Δt
    ẋ̂           = ẋ̂_prev + α(d_cutoff, Δt) (ẋ_raw − ẋ̂_prev)
    f_c         = min_cutoff + β |ẋ̂|
    x̂           = x̂_prev + α(f_c, Δt) (x − x̂_prev)

The paper filters each coordinate on its own; for a position vector we use the speed |ẋ̂| (the norm
over the last axis) so the cutoff is the same for every axis (isotropic, `vector=True`). For an
orientation the same filter runs on the sphere of unit quaternions (x, y, z, w): the angular velocity
is ω_raw = log(q̂_prev⁻¹ q) / Δt, the cutoff uses |ω̂|, and the update is a slerp q̂ = slerp(q̂_prev, q, α).

Batches: `x` may carry any leading channel shape (…, D); `filter_sequence` runs N samples in time
order (a leading axis), the same code serving one sample live or a whole recording offline.
Units: cutoffs in Hz, Δt in seconds, β in Hz per (unit of x per second). Pure numpy, no clocks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .rotations import quat_conj, quat_mul, quat_normalize, quat_slerp, quat_to_rotvec


def smoothing_factor(dt, cutoff):
    """α = r / (r + 1) with r = 2π f_c Δt: the exponential smoothing factor of a low-pass at f_c Hz."""
    r = 2.0 * np.pi * np.asarray(cutoff, dtype=float) * np.asarray(dt, dtype=float)
    return r / (r + 1.0)


@dataclass(frozen=True)
class OneEuroParams:
    """min_cutoff (Hz): smoothing at rest; beta: cutoff gained per unit of speed; d_cutoff (Hz): the
    derivative's low-pass."""

    min_cutoff: float = 1.0
    beta: float = 0.0
    d_cutoff: float = 1.0

    def __post_init__(self) -> None:
        if not (self.min_cutoff > 0 and self.d_cutoff > 0 and self.beta >= 0):
            raise ValueError(f"One Euro parameters need min_cutoff > 0, d_cutoff > 0, beta ≥ 0 (got {self})")


class OneEuroFilter:
    """One Euro filter over vectors (…, D); state is the previous estimate, its derivative and time."""

    def __init__(self, params: OneEuroParams = OneEuroParams(), *, vector: bool = True) -> None:
        self.params = params
        self.vector = vector
        self.reset()

    def reset(self) -> None:
        self.x: np.ndarray | None = None
        self.dx: np.ndarray | None = None
        self.t: float | None = None

    def __call__(self, x, t: float) -> np.ndarray:
        """Filter one sample `x` (…, D) taken at time `t` (s); returns the estimate (…, D)."""
        x = np.asarray(x, dtype=float)
        if self.x is None or self.t is None:
            self.x, self.dx, self.t = x.copy(), np.zeros_like(x), float(t)
            return self.x.copy()
        dt = float(t) - self.t
        if dt <= 0.0:           # a repeated or out-of-order time carries no rate information
            return self.x.copy()
        p = self.params
        dx_raw = (x - self.x) / dt
        self.dx = self.dx + smoothing_factor(dt, p.d_cutoff) * (dx_raw - self.dx)
        speed = np.linalg.norm(self.dx, axis=-1, keepdims=True) if self.vector else np.abs(self.dx)
        a = smoothing_factor(dt, p.min_cutoff + p.beta * speed)
        self.x = self.x + a * (x - self.x)
        self.t = float(t)
        return self.x.copy()

    def filter_sequence(self, x, t) -> np.ndarray:
        """Filter N samples (N, …, D) at times t (N,), in order; returns (N, …, D)."""
        x = np.asarray(x, dtype=float)
        out = np.empty_like(x)
        for i, ti in enumerate(np.asarray(t, dtype=float)):
            out[i] = self(x[i], ti)
        return out


class OneEuroQuatFilter:
    """One Euro filter on unit quaternions (…, 4): angular speed sets the cutoff, slerp smooths."""

    def __init__(self, params: OneEuroParams = OneEuroParams()) -> None:
        self.params = params
        self.reset()

    def reset(self) -> None:
        self.q: np.ndarray | None = None
        self.w: np.ndarray | None = None        # filtered angular velocity (…, 3), rad/s, body frame
        self.t: float | None = None

    def __call__(self, q, t: float) -> np.ndarray:
        q = quat_normalize(np.asarray(q, dtype=float))
        if self.q is None or self.t is None:
            self.q, self.w, self.t = q.copy(), np.zeros(q.shape[:-1] + (3,)), float(t)
            return self.q.copy()
        dt = float(t) - self.t
        if dt <= 0.0:
            return self.q.copy()
        p = self.params
        w_raw = quat_to_rotvec(quat_mul(quat_conj(self.q), q)) / dt
        self.w = self.w + smoothing_factor(dt, p.d_cutoff) * (w_raw - self.w)
        a = smoothing_factor(dt, p.min_cutoff + p.beta * np.linalg.norm(self.w, axis=-1))
        self.q = quat_normalize(quat_slerp(self.q, q, a))
        self.t = float(t)
        return self.q.copy()

    def filter_sequence(self, q, t) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        out = np.empty_like(q)
        for i, ti in enumerate(np.asarray(t, dtype=float)):
            out[i] = self(q[i], ti)
        return out


class OneEuroPose:
    """Position (3,) and orientation (4,) of a tracked tool filtered together, one call per sample."""

    def __init__(self, position: OneEuroParams, rotation: OneEuroParams) -> None:
        self.pos = OneEuroFilter(position, vector=True)
        self.rot = OneEuroQuatFilter(rotation)

    def reset(self) -> None:
        self.pos.reset()
        self.rot.reset()

    def __call__(self, p, q, t: float) -> tuple[np.ndarray, np.ndarray]:
        return self.pos(p, t), self.rot(q, t)
