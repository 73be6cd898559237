"""A driver's device I/O in its own process, so a busy frame can never starve the link.

Under CPython a thread that waits on a device gives up the GIL at every read and then waits for it
again, up to the 5 ms switch interval while the render loop computes: a link thread gets a few
hundred wake-ups a second at most and falls behind a CAN bus at 500 frames/s (issue #12: 143 of
~1,200 samples, heartbeats "lost" while the encoders kept sending). Here the driver runs in a child
process (multiprocessing, spawn), with its own GIL, and pushes into the app's RingBuffer moved into
shared memory (`RingBuffer.share`): the app's side stays `drv.start(ring)` / `ring.read_new()` /
`drv.status()`.

    drv = open_source("can://slcan//dev/ttyACM0?rig=drill_rail", io="process")

(The child is spawned, so a script using this needs multiprocessing's usual
`if __name__ == "__main__":` guard; the `toolpuppet` command has it.)

The child builds the same driver from the same URI (and context), opens, runs and records it:
recording happens on the I/O side, into the session directory, with a Recorder that writes stream
files only; the app's Recorder keeps manifest.json, adopts the child's stream entries and takes
over its `failure` (e.g. disk full), so the app reports it as for a recording of its own.

Control is a Pipe with one request at a time; `status()` never waits on the child after the first
answer: it returns the newest status received and asks for the next (one call old; the sample
count and age and the ring drops are the app's own, exact). If the child dies, the status says so and the source is
"disconnected"; the app keeps running.
"""

from __future__ import annotations

import multiprocessing as mp
import pickle
import threading
import time
from dataclasses import replace
from types import SimpleNamespace

from .base import Driver, SourceError, SourceStatus
from .ring import RingBuffer

START_TIMEOUT_S = 30.0      # a spawned interpreter imports numpy and python-can: seconds on a loaded machine
REPLY_TIMEOUT_S = 10.0


def io_context(context: dict) -> dict:
    """The app's context as the child gets it (pickled). A ToolProfile whose expressions are
    compiled to closures does not pickle; drivers read only its tool kind and extras of it (the
    IMU's pivot model: drivers.pivot.pivot_for_profile), so those go instead."""
    out = {}
    for key, value in context.items():
        try:
            pickle.dumps(value)
        except (pickle.PicklingError, AttributeError, TypeError):
            if key != "profile":
                continue
            kind = getattr(getattr(value, "tool", None), "kind", "generic")
            value = SimpleNamespace(tool=SimpleNamespace(kind=kind), extras=dict(getattr(value, "extras", None) or {}))
        out[key] = value
    return out


def _child_main(conn, uri: str, context: dict) -> None:
    """The I/O process: build the driver, then serve the parent's requests until "close"."""
    from .session import Recorder
    from .uri import build_driver

    drv = rec = None
    try:
        drv, _ = build_driver(uri, "thread", context)
    except Exception as e:   # SourceError and the like: the parent built the same URI, so this is rare
        conn.send(("error", f"{type(e).__name__}: {e}" if not isinstance(e, SourceError) else str(e)))
        return
    conn.send(("ready", None))

    def entries():
        return [dict(e) for e in rec.manifest["streams"]] if rec is not None else []

    while True:
        try:
            cmd, arg = conn.recv()
        except (EOFError, OSError):     # the app went away: stop the device cleanly
            cmd, arg = "close", None
        try:
            if cmd == "status":
                reply = (drv.status(), drv.running, rec.failure if rec is not None else None)
            elif cmd == "open":
                drv.open()
                reply = None
            elif cmd == "start":
                name, capacity, source = arg
                drv.start(RingBuffer.attach(name, capacity, source))
                reply = None
            elif cmd == "record":
                rec = Recorder(arg, source_uri=uri, owns_manifest=False)
                drv.record_to(rec)
                reply = entries()
            elif cmd in ("stop_recording", "close"):
                if cmd == "close":
                    drv.close()
                elif rec is not None:
                    drv.stop_recording()
                if rec is not None:
                    rec.close()
                reply = entries()
                rec = None if cmd == "stop_recording" else rec
            else:
                raise ValueError(f"unknown request {cmd!r}")
        except SourceError as e:
            conn.send(("error", str(e)))
            continue
        except Exception as e:   # reported to the app as one line; the child keeps serving
            conn.send(("error", f"{cmd} failed in the I/O process: {type(e).__name__}: {e}"))
            continue
        try:
            conn.send((cmd, reply))
        except (BrokenPipeError, OSError):
            cmd = "close"
        if cmd == "close":
            return


class ProcessDriver(Driver):
    """Runs `uri`'s driver in a child process (module docstring); `inner` is the same driver built
    here, for its name, scheme and options (and the URI's errors, given before anything starts)."""

    def __init__(self, uri: str, inner: Driver, context: dict | None = None) -> None:
        super().__init__(inner.name)
        self.uri, self.inner, self.context = uri, inner, io_context(context or {})
        self.scheme = inner.scheme
        self.records_while_running = inner.records_while_running
        self._proc = None
        self._conn = None
        self._call_lock = threading.Lock()
        self._asked = False                  # a status request is on its way
        self._status: SourceStatus | None = None
        self._child_running = False
        self._pending_recorder = None
        self._recorder = None

    # --- the pipe -------------------------------------------------------------------------------
    def _take(self, reply) -> object:
        tag, value = reply
        if tag == "status":
            self._status, self._child_running, failure = value
            self._asked = False
            rec = self._recorder
            if failure and rec is not None and rec.failure is None:
                rec.failure = failure        # the app's Recorder says what stopped the recording
        return tag, value

    def _call(self, cmd: str, arg=None, timeout: float = REPLY_TIMEOUT_S):
        """Send one request and wait for its answer (status answers on the way are kept)."""
        with self._call_lock:
            if self._conn is None:
                raise SourceError(f"{self.name}: the I/O process is not running")
            try:
                self._conn.send((cmd, arg))
                end = time.monotonic() + timeout
                while True:
                    if not self._conn.poll(max(0.0, end - time.monotonic())):
                        raise SourceError(f"{self.name}: the I/O process did not answer {cmd!r} within {timeout:.0f} s")
                    tag, value = self._take(self._conn.recv())
                    if tag == "error":
                        raise SourceError(value)
                    if tag == cmd:
                        return value
            except (EOFError, OSError) as e:
                raise SourceError(f"{self.name}: the I/O process stopped ({type(e).__name__})") from None

    def _spawn(self) -> None:
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_child_main, args=(child, self.uri, self.context),
                           name=f"toolpuppet-io-{self.scheme}", daemon=True)
        proc.start()
        child.close()
        if not parent.poll(START_TIMEOUT_S):
            proc.kill()
            raise SourceError(f"{self.name}: the I/O process did not start within {START_TIMEOUT_S:.0f} s")
        try:
            tag, value = parent.recv()
        except EOFError:
            raise SourceError(f"{self.name}: the I/O process exited at start (exit code {proc.exitcode})") from None
        if tag == "error":
            proc.join(2.0)
            raise SourceError(value)
        self._proc, self._conn = proc, parent

    # --- life cycle -----------------------------------------------------------------------------
    def open(self) -> None:
        if self._opened:
            return
        self._state = "connecting"
        if self._proc is None:
            self._spawn()
        try:
            if self._pending_recorder is not None:   # before the open: some drivers set it up there
                rec, self._pending_recorder = self._pending_recorder, None
                self.record_to(rec)
            self._call("open")
        except SourceError:
            self._shutdown()
            self._state = "closed"
            raise
        self._opened = True
        self._state = "connected"

    def start(self, ring: RingBuffer) -> None:
        if self._ring is not None:
            raise RuntimeError(f"{self.name}: already started")
        self.open()
        self._ring = ring
        ring.source = self.name
        self._call("start", (ring.share(), ring.capacity, self.name))
        ring.unlink_shared()       # both processes hold the mapping; no name is left behind

    def close(self, timeout: float = 2.0) -> None:
        if self._proc is not None:
            try:
                entries = self._call("close", timeout=max(timeout, REPLY_TIMEOUT_S))
                self._adopt(entries)
            except SourceError:
                pass
            self._shutdown(timeout)
        self._opened = False
        self._state = "closed"

    def _shutdown(self, timeout: float = 2.0) -> None:
        proc, self._proc = self._proc, None
        conn, self._conn = self._conn, None
        if conn is not None:
            conn.close()
        if proc is not None:
            proc.join(timeout)
            if proc.is_alive():
                proc.kill()
                proc.join(timeout)

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.is_alive() and self._child_running

    def join(self, timeout: float | None = None) -> bool:
        end = None if timeout is None else time.monotonic() + timeout
        while self.running:
            if end is not None and time.monotonic() >= end:
                return False
            time.sleep(0.05)
            self.status()
        return True

    # --- recording ------------------------------------------------------------------------------
    def record_to(self, recorder) -> None:
        """Record on the I/O side into `recorder`'s directory; `recorder` adopts the streams."""
        if self._proc is None:
            self._pending_recorder = recorder     # the child does it once it exists (open)
            return
        self._recorder = recorder
        self._adopt(self._call("record", str(recorder.dir)))

    def stop_recording(self) -> None:
        self._pending_recorder = None
        if self._proc is not None and self._recorder is not None:
            self._adopt(self._call("stop_recording"))
        self._recorder = None

    def _adopt(self, entries) -> None:
        if entries and self._recorder is not None:
            self._recorder.adopt_streams(entries)

    # --- status ---------------------------------------------------------------------------------
    def status(self) -> SourceStatus:
        """The child's newest status (never waits after the first), with this side's ring counts."""
        if self._conn is not None and self._call_lock.acquire(blocking=False):
            try:
                if self._status is None and not self._asked:
                    self._conn.send(("status", None))
                    self._asked = True
                    self._conn.poll(REPLY_TIMEOUT_S)
                while self._conn.poll():
                    self._take(self._conn.recv())
                if not self._asked:
                    self._conn.send(("status", None))
                    self._asked = True
            except (EOFError, OSError):
                self._child_running = False
            finally:
                self._call_lock.release()
        st = self._status
        if st is None:
            return SourceStatus(self.name, self._state, self._state == "connected", 0.0, float("inf"),
                                0, 0, 0, 0, 0, 0, "", {})
        ring = self._ring
        if self._proc is None:
            st = replace(st, state=self._state, connected=False)
        elif not self._proc.is_alive():
            st = replace(st, state="disconnected", connected=False,
                         last_error=f"the I/O process exited (code {self._proc.exitcode})")
        if ring is None:
            return st
        latest = ring.latest()
        age = float("inf") if latest is None else (time.monotonic_ns() - latest.host_time_ns) * 1e-9
        return replace(st, last_sample_age_s=age, samples=ring.written, ring_drops=ring.dropped,
                       drops=st.device_drops + ring.dropped)
