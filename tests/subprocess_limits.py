"""Running the command line in a subprocess with its address space and run time bounded, so a test
of hostile input fails (instead of taking the machine) when the program would hang or blow up."""

from __future__ import annotations

import resource
import subprocess
import time
from dataclasses import dataclass


@dataclass
class Limited:
    returncode: int
    stdout: str
    stderr: str
    wall_s: float


def run_limited(cmd: list[str], *, memory_mib: int = 2048, seconds: float = 60.0, **kw) -> Limited:
    """`cmd` under RLIMIT_AS = `memory_mib` and a `seconds` timeout (the test fails on timeout)."""
    def limit():
        cap = memory_mib * 2**20
        resource.setrlimit(resource.RLIMIT_AS, (cap, cap))

    t0 = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds, preexec_fn=limit, **kw)
    return Limited(r.returncode, r.stdout, r.stderr, time.perf_counter() - t0)
