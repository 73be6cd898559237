"""Test helpers for threads and devices: wait for a condition, list the drivers' threads."""

from __future__ import annotations

import threading
import time


def wait_for(cond, timeout: float = 5.0, step: float = 0.005) -> bool:
    """Poll `cond` until it is true or `timeout` s pass; its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(step)
    return bool(cond())


def driver_threads() -> list[threading.Thread]:
    """The live driver threads (named toolpuppet-…)."""
    return [t for t in threading.enumerate() if t.name.startswith("toolpuppet-") and t.is_alive()]
