"""When an event-mode CAN encoder latched each reading, from the host times its TPDOs were received.

An encoder on its own timer sends a reading every P seconds; what the host sees is the receive
time, later by a delay d ≥ 0 (bus load, adapter, host). `LatchClock` recovers the latch times (the
lower envelope of a line fit over the readings: see the class); `frame_bits` gives the frame's
own wire time, which the decoder (drivers/can_decoder.py) subtracts as well: a frame is received
at the soonest its wire time after the latch.
"""

from __future__ import annotations

from collections import deque

import numpy as np


class LatchClock:
    """When an event-mode encoder latched each reading, from the host times it was received.

    A node on its own timer latches every P seconds; a reading arrives d ≥ 0 later (bus load,
    adapter, host). Each reading gets a period index k; P is the least-squares slope of the last FIT
    receive times over k (refitted on the lower half of its residuals, the late tail left out), and
    the estimate is a + P·k with a the least residual of the last OFFSET readings: the lower
    envelope, with no upward leak to bias it late, never later than the receive time. The fit
    follows drift and a changed period. One index
    is counted per reading: a delay can exceed a period, so one gap says nothing sure about a lost
    reading. A lost one leaves the estimate whole periods early, which shows as every one of the
    last WINDOW readings arriving more than half a period after its estimate: their indices then
    move on by those whole periods. A silence of more than RESET periods starts over (the node
    restarted, or its timer changed).
    """

    RESET = 8.0
    WINDOW = 8
    OFFSET = 32
    FIT = 256
    REFIT = 16      # the period is refitted every REFIT readings (every one while fewer)

    def __init__(self, nominal_period_s: float) -> None:
        self.nominal_ns = max(1.0, nominal_period_s * 1e9)
        self.reset()

    def reset(self) -> None:
        self.k = self.first = 0
        self.last = 0
        self.seen: deque[tuple[int, int]] = deque(maxlen=self.FIT)   # (index, receive − first receive, ns)
        self.lag: deque[float] = deque(maxlen=self.WINDOW)         # receive − estimate, ns (≥ 0)
        self.period_ns = self.nominal_ns

    def _line(self, refit: bool) -> tuple[float, float]:
        """(a, P) of the line t ≈ a + P·k: P by least squares over the readings kept (refitted on the
        lower half, the late tail left out; nominal below 3 readings), a the least residual of the
        last OFFSET readings."""
        if refit and len(self.seen) >= 3:
            k = np.fromiter((s[0] for s in self.seen), float, len(self.seen))
            t = np.fromiter((s[1] for s in self.seen), float, len(self.seen))
            p = _slope(k, t)
            low = t - p * k <= np.median(t - p * k)
            self.period_ns = _slope(k[low], t[low]) if np.ptp(k[low]) > 0 else p
        p = self.period_ns
        n = len(self.seen)
        return min(self.seen[i][1] - p * self.seen[i][0] for i in range(max(0, n - self.OFFSET), n)), p

    def update(self, t_ns: int) -> int:
        """The estimated latch host time of a reading received at `t_ns`."""
        if self.seen and (t_ns - self.last > self.RESET * self.period_ns or t_ns < self.last):
            self.reset()
        if not self.seen:
            self.first = self.last = t_ns
            self.seen.append((0, 0))
            return t_ns
        self.k += 1
        self.last = t_ns
        self.seen.append((self.k, t_ns - self.first))
        a, p = self._line(self.k < self.REFIT or self.k % self.REFIT == 0)
        est = int(min(t_ns, self.first + a + p * self.k))
        self.lag.append(t_ns - est)
        least = min(self.lag)
        if len(self.lag) == self.WINDOW and least > 0.5 * p:
            j = round(least / p)
            self.k += j
            n = len(self.seen)
            self.seen = deque(((k + j, t) if i >= n - self.WINDOW else (k, t) for i, (k, t) in enumerate(self.seen)),
                              maxlen=self.FIT)
            self.lag = deque((x - j * p for x in self.lag), maxlen=self.WINDOW)
            a, p = self._line(True)
            est = int(min(t_ns, self.first + a + p * self.k))
        return est


def frame_bits(dlc: int) -> int:
    """The fewest bits a classic 11-bit-id data frame of `dlc` bytes takes on the wire to its end of
    frame (no stuff bits): SOF, id, RTR, IDE, r0, DLC, data, CRC, its delimiter, ACK slot and delimiter, EOF."""
    return 1 + 11 + 3 + 4 + 8 * dlc + 15 + 1 + 2 + 7


def _slope(k: np.ndarray, t: np.ndarray) -> float:
    """The least-squares slope of t over k."""
    kc = k - k.mean()
    return float(kc @ (t - t.mean()) / (kc @ kc))
