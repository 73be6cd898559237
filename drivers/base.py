"""The one driver interface every source implements (sim, csv, serial IMU, replay; later CAN, OAK).

    drv = open_source("serial:///dev/ttyUSB0?protocol=witmotion")   # see drivers.uri
    ring = RingBuffer()
    drv.open()            # raises SourceError with a message for the user if the device is absent
    drv.start(ring)       # the driver's own thread reads the device into the ring buffer
    drv.status()          # connected, sample rate, age of last sample, error/drop counts, last error
    drv.close()           # stops and joins the thread, releases the device (idempotent)

A subclass implements `_open()`, `_run(stop)` and `_close()`; `_run` calls `self._emit(sample)` for
every sample and `self._error(text)` for every problem it survives. Drivers are context managers.
A driver over a link that can vanish (serial port, CAN bus) derives from `LinkDriver`, which
re-opens the link with back-off.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Any, Callable, ClassVar

from toolpuppet.core.config_reader import number_from_text
from toolpuppet.core.errors import ToolpuppetError

from .ring import RingBuffer
from .sample import ToolSample


RATE_WINDOW_NS = 1_000_000_000   # the sample rate is measured over the newest second of valid samples
RATE_MIN_SPAN_S = 0.1


class SourceError(ToolpuppetError):
    """A source cannot be opened or configured; the message says what to check."""


@dataclass(frozen=True)
class Option:
    """One URI query option a driver accepts: ``parse(text) -> value``, a default and a help line."""

    parse: Callable[[str], Any]
    default: Any
    help: str
    choices: tuple[str, ...] | None = None


def number_option(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False,
                  integer: bool = False) -> Callable[[str], float | int]:
    """An `Option` parser: a finite number (whole when `integer`) in [lo, hi], lo excluded when
    `lo_open`; the same checks as the command line's numbers (core.config_reader.number_from_text)."""
    def parse(text: str):
        return number_from_text(text, lo=lo, hi=hi, lo_open=lo_open, integer=integer)
    return parse


BAUD = number_option(50, 12_000_000, integer=True)
"""A serial line rate, bit/s (pyserial overflows on a 20-digit one)."""
SEED = number_option(0, 2**32 - 1, integer=True)


def parse_bool(text: str) -> bool:
    """A yes/no URI option: 1/true/yes/on or 0/false/no/off."""
    if text.lower() in ("1", "true", "yes", "on"):
        return True
    if text.lower() in ("0", "false", "no", "off"):
        return False
    raise ValueError("needs 1 or 0")


def parse_speed(text: str) -> float:
    """A playback speed URI option: a finite number > 0 (1 = real time), or max (as fast as possible)."""
    if text in ("max", "fast"):
        return math.inf
    try:
        v = float(text)
    except ValueError:
        v = math.nan
    if not (v > 0 and math.isfinite(v)):
        raise ValueError("must be a number > 0 (1 = real time), or max")
    return v


def wait_until_due(stop: threading.Event, start_ns: int, rel_s: float, speed: float) -> bool:
    """Pace a replay: wait until what was recorded `rel_s` seconds into the take is due, at `speed` ×
    real time from the replay's start (`start_ns`, monotonic); no wait at speed=max. False when
    `stop` was set first."""
    if math.isinf(speed):
        return True
    wait = (start_ns + rel_s / speed * 1e9 - time.monotonic_ns()) * 1e-9
    return not (wait > 0 and stop.wait(wait))


@dataclass(frozen=True)
class SourceStatus:
    source: str
    state: str                   # "closed", "connecting", "connected", "disconnected", "finished"
    connected: bool
    sample_rate_hz: float        # measured over the last ~second of samples
    last_sample_age_s: float     # since the newest sample arrived (inf if none yet)
    samples: int                 # samples emitted
    errors: int                  # checksum failures, rejected records, I/O errors survived
    drops: int                   # samples known lost: device counter gaps + ring overwrites
    ring_drops: int
    device_drops: int
    reconnects: int
    last_error: str
    detail: dict

    def line(self) -> str:
        """One human line for the console, e.g. for `toolpuppet live`."""
        age = "—" if math.isinf(self.last_sample_age_s) else f"{self.last_sample_age_s * 1e3:.0f} ms"
        s = (f"{self.source}: {self.state}, {self.sample_rate_hz:.1f} Hz, last sample {age} ago, "
             f"{self.samples} samples, {self.errors} errors, {self.drops} drops")
        if self.reconnects:
            s += f", {self.reconnects} reconnects"
        if self.last_error:
            s += f"; last error: {self.last_error}"
        return s


class Driver:
    """Base class: thread, stop event, counters and status; subclasses do the device work."""

    scheme: ClassVar[str] = ""
    usage: ClassVar[str] = ""
    options: ClassVar[dict[str, Option]] = {}

    # True for a replay at speed=max: its samples keep the recording's host times, so the status
    # age counts from when the newest sample was emitted, not from its host time.
    recorded_clock = False

    def __init__(self, name: str) -> None:
        self.name = name
        self._ring: RingBuffer | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._state = "closed"
        self._samples = 0
        self._errors = 0
        self._device_drops = 0
        self._reconnects = 0
        self._last_error = ""
        self._last_host_ns = 0
        self._last_emit_ns = 0         # when the newest sample was emitted, on this host's monotonic clock
        self._rate_times: deque[int] = deque()    # host times of the valid samples of the last second
        self._opened = False
        self.recorder = None           # a session.StreamWriter for raw bytes (see record_to)
        self._sample_rec = None        # a session.StreamWriter for decoded samples
        self.on_sample: Callable[[ToolSample], None] | None = None

    # --- construction from a URI ----------------------------------------------------------------
    @classmethod
    def parse_options(cls, query: dict[str, str]) -> dict[str, Any]:
        """Validate URI options against `cls.options`; an unknown or bad one is a SourceError."""
        out = {}
        for key, text in query.items():
            if key not in cls.options:
                valid = ", ".join(f"{k} ({o.help})" for k, o in cls.options.items()) or "none"
                raise SourceError(f"unknown option {key!r} for {cls.scheme}:// sources; valid options: {valid}")
            opt = cls.options[key]
            if opt.choices is not None and text not in opt.choices:
                raise SourceError(f"{cls.scheme}:// option {key}={text!r} is not one of {', '.join(opt.choices)}")
            try:
                out[key] = opt.parse(text)
            except (TypeError, ValueError) as e:
                raise SourceError(f"{cls.scheme}:// option {key}={text!r}: {e or 'bad value'} ({opt.help})") from None
        for key, opt in cls.options.items():
            out.setdefault(key, opt.default)
        return out

    # Whether the device I/O can run in a process of its own (drivers.io_process): a real link
    # (serial port, CAN adapter), not a file, a generator or an in-process bus.
    io_process = False

    # Whether record_to may be called while the source runs (a take started from the viewer's key);
    # False where recording is set up when the device opens.
    records_while_running = True

    def record_to(self, recorder) -> None:
        """Record this source into a session.Recorder (before open/start, or while it runs where
        `records_while_running`).

        The default records the decoded samples ("samples" stream); drivers with raw input
        (serial bytes, CAN frames, camera frames) override this to record the raw input instead.
        """
        self._sample_rec = recorder.open_stream(self.scheme or "source", "samples", uri=self.name)

    def stop_recording(self) -> None:
        """Stop writing into the recorder given to `record_to` (its owner closes it); the source
        keeps running."""
        self.recorder = None
        self._sample_rec = None

    # --- life cycle ---------------------------------------------------------------------------
    def open(self) -> None:
        """Open the device (or file); raises SourceError with a message for the user."""
        if self._opened:
            return
        self._state = "connecting"
        self._open()
        self._opened = True
        self._state = "connected"

    def start(self, ring: RingBuffer) -> None:
        """Run the driver into `ring` on its own (daemon) thread; opens first if needed."""
        if self._thread is not None:
            raise RuntimeError(f"{self.name}: already started")
        self.open()
        self._ring = ring
        ring.source = self.name
        self._stop.clear()
        self._thread = threading.Thread(target=self._thread_main, name=f"toolpuppet-{self.scheme}", daemon=True)
        self._thread.start()

    def close(self, timeout: float = 2.0) -> None:
        """Stop the thread, join it and release the device. Safe to call twice."""
        self._stop.set()
        t = self._thread
        if t is not None and t is not threading.current_thread():
            t.join(timeout)
            if t.is_alive():
                raise RuntimeError(f"{self.name}: driver thread did not stop within {timeout} s")
        self._thread = None
        if self._opened:
            try:
                self._close()
            finally:
                self._opened = False
        self._state = "closed"

    def join(self, timeout: float | None = None) -> bool:
        """Wait for a finite source (a file, a replay) to finish; True when it has."""
        t = self._thread
        if t is None:
            return True
        t.join(timeout)
        return not t.is_alive()

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def __enter__(self):
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def _thread_main(self) -> None:
        try:
            self._run(self._stop)
            if not self._stop.is_set():
                self._state = "finished"
        except Exception as e:  # the app keeps running; the status says why the source stopped
            self._error(f"driver stopped: {type(e).__name__}: {e}")
            self._state = "disconnected"

    # --- for subclasses -----------------------------------------------------------------------
    def _open(self) -> None:
        pass

    def _run(self, stop: threading.Event) -> None:
        raise NotImplementedError

    def _close(self) -> None:
        pass

    def _emit(self, sample: ToolSample) -> None:
        ring = self._ring
        if ring is not None:
            ring.push(sample)
        self._samples += 1
        h = sample.host_time_ns
        self._last_host_ns = h
        self._last_emit_ns = time.monotonic_ns() if self.recorded_clock else h
        if sample.valid:
            times = self._rate_times
            times.append(h)
            while h - times[0] > RATE_WINDOW_NS:
                times.popleft()
        if self._sample_rec is not None:
            self._sample_rec.sample(sample)
        if self.on_sample is not None:
            self.on_sample(sample)

    def _error(self, text: str) -> None:
        self._errors += 1
        self._last_error = text

    # A replay's stream that ends inside a record (a session.SessionTruncatedWarning: file, offset):
    # replayed up to the cut, counted as an error and named in the status.
    truncated = None

    def _stream_truncated(self, warning) -> None:
        self.truncated = warning
        self._error(str(warning))

    def _set_state(self, state: str) -> None:
        if state == "connected" and self._state == "disconnected":
            self._reconnects += 1
        self._state = state
        if state != "connected":
            self._rate_times.clear()

    # --- status -------------------------------------------------------------------------------
    def extra_status(self) -> dict:
        """Driver-specific counters (parser statistics, port, baud …)."""
        return {}

    def status(self) -> SourceStatus:
        now = time.monotonic_ns()
        age = math.inf if self._samples == 0 else (now - self._last_emit_ns) * 1e-9
        times = self._rate_times
        try:                                  # (the driver thread may clear it meanwhile)
            n, span = len(times), (times[-1] - times[0]) * 1e-9
        except IndexError:
            n, span = 0, 0.0
        # valid samples over the last second of them: right from ~0.1 s after a (re)connect
        rate = (n - 1) / span if span >= RATE_MIN_SPAN_S else 0.0
        if self._samples and age > 2.0:
            rate = 0.0
        ring_drops = self._ring.dropped if self._ring is not None else 0
        return SourceStatus(self.name, self._state, self._state == "connected", rate, age, self._samples,
                            self._errors, self._device_drops + ring_drops, ring_drops, self._device_drops,
                            self._reconnects, self._last_error, self.extra_status())


RETRY_MIN_S = 0.05     # first wait before re-opening a lost link; it doubles up to `retry_max`


class LinkDriver(Driver):
    """A driver over a link that can vanish (a serial port, a CAN bus) and is re-opened.

    A failure closes the link (`_drop_link`: state "disconnected", an event in the recording) and
    `_run` re-opens it, waiting 50 ms, then twice as long after each failed attempt, at most
    `retry_max` s. A subclass implements `_connect()` (open the device and `_attach` it, or raise
    SourceError), `_serve(link, stop)` (one read and decode; `_drop_link(why)` when the link
    failed) and `_close_link(link)`. I/O problems are counted apart, in `_io_errors`.
    """

    def __init__(self, name: str, retry_max: float = 2.0) -> None:
        super().__init__(name)
        self.retry_max = retry_max
        self._link = None
        self._lock = threading.Lock()      # guards _link between the thread and close()
        self._io_errors = 0

    def _connect(self) -> None:
        raise NotImplementedError

    def _serve(self, link, stop: threading.Event) -> None:
        raise NotImplementedError

    def _close_link(self, link) -> None:
        raise NotImplementedError

    def _attach(self, link) -> None:
        with self._lock:
            self._link = link

    def _detach(self):
        with self._lock:
            link, self._link = self._link, None
        return link

    def _open(self) -> None:
        self._connect()

    def _run(self, stop: threading.Event) -> None:
        backoff = RETRY_MIN_S
        while not stop.is_set():
            link = self._link
            if link is not None:
                self._serve(link, stop)
                continue
            if stop.wait(backoff):
                break
            try:
                self._connect()
            except SourceError as e:
                self._last_error = str(e).splitlines()[0]
                backoff = min(backoff * 2.0, self.retry_max)
                continue
            backoff = RETRY_MIN_S
            self._set_state("connected")

    def _drop_link(self, why: str) -> None:
        """Close the link after a failure; `_run` re-opens it."""
        link = self._detach()
        if link is not None:
            try:
                self._close_link(link)
            except Exception:
                pass
        self._io_error(why)
        self._set_state("disconnected")
        self._event(f"disconnected: {why}")

    def _close(self) -> None:
        link = self._detach()
        if link is not None:
            self._close_link(link)

    def _io_error(self, text: str) -> None:
        self._io_errors += 1
        super()._error(text)

    def _event(self, text: str) -> None:
        """A connection event into the recording, if one is made."""
        if self.recorder is not None:
            self.recorder.event(text, time.monotonic_ns())
