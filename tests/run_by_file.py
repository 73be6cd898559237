"""Run the test suite one test file per pytest process (what `make test` and CI run).

The suite drives native libraries that keep process-wide state — Mesa's EGL contexts, depthai's
host pipelines and their threads, glfw — and one long process accumulated enough of it to crash
intermittently (SIGSEGV deep into a full run, never with any file alone). A process per file keeps
every file's native state to itself; the cost is ~1 s of imports per file.

    python tests/run_by_file.py [pytest args...]     # e.g. -x, -k expr

Prints one line per file and closes with the totals as `N passed, N failed, N skipped`; exits 1 if
any file failed or crashed.
"""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

COUNTS = ("passed", "failed", "errors", "skipped", "xfailed", "xpassed")


def main(argv: list[str]) -> int:
    files = sorted(Path(__file__).resolve().parent.glob("test_*.py"))
    totals = dict.fromkeys(COUNTS, 0)
    broken = []
    for f in files:
        r = subprocess.run([sys.executable, "-m", "pytest", str(f), "-q", *argv],
                           capture_output=True, text=True)
        tail = (r.stdout.strip().splitlines() or [""])[-1]
        got = {k: int(m.group(1)) for k in COUNTS
               for m in [re.search(rf"(\d+) {k if k != 'errors' else 'errors?'}\b", tail)] if m}
        for k, v in got.items():
            totals[k] += v
        ok = r.returncode in (0, 5)          # 5: every test deselected by -k
        print(f"{f.name:40s} {tail if ok else f'FAILED (exit {r.returncode})'}", flush=True)
        if not ok:
            broken.append(f.name)
            print(r.stdout[-6000:] + r.stderr[-3000:], flush=True)
            if r.returncode < 0 or r.returncode > 128:   # a crash: count the file as one failure
                totals["failed"] += 0 if got.get("failed") else 1
            if "-x" in argv:
                break
    extra = ", ".join(f"{totals[k]} {k}" for k in ("xfailed", "xpassed", "errors") if totals[k])
    if broken:
        print("failing files: " + ", ".join(broken))
    if extra:
        print(f"also: {extra}")
    print(f"{totals['passed']} passed, {totals['failed']} failed, {totals['skipped']} skipped")
    return 1 if broken else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
