"""GL plumbing for the renderer, the window and the viewer app: an offscreen context (EGL),
`gl_flush`, the llvmpipe thread setting, wall time per render pass, the uniform cache and write
masks the render passes share, and PNG I/O.
"""

from __future__ import annotations

import os
import time
from typing import Callable

import moderngl
import numpy as np


def save_png(path, img: np.ndarray) -> None:
    from PIL import Image
    Image.fromarray(np.ascontiguousarray(img)).save(path)


def load_png(path) -> np.ndarray:
    from PIL import Image
    return np.asarray(Image.open(path).convert("RGB"))


def _load_gl_flush() -> Callable[[], None]:
    import ctypes
    import ctypes.util
    for name in ("libOpenGL.so.0", "libGL.so.1", ctypes.util.find_library("OpenGL"), ctypes.util.find_library("GL")):
        if name:
            try:
                return ctypes.CDLL(name).glFlush
            except (OSError, AttributeError):
                continue
    return lambda: None


def leave_a_core_for_python() -> None:
    """Mesa's llvmpipe rasterises on one thread per CPU by default, and so competes with the Python
    thread that animates and submits the next frame while it rasterises this one; one raster thread
    fewer (unless LP_NUM_THREADS is set) lets the two overlap (2 CPUs, ghost and HUD on: 20 -> 16 ms
    a frame). Call before the process's first GL context; other GL drivers ignore it."""
    cpus = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    os.environ.setdefault("LP_NUM_THREADS", str(max(1, cpus - 1)))


def headless_context() -> moderngl.Context:
    """An offscreen OpenGL 3.3 context through EGL."""
    leave_a_core_for_python()
    return moderngl.create_standalone_context(backend="egl", require=330)


gl_flush = _load_gl_flush()
gl_flush.__doc__ = """glFlush on the current context (moderngl has none; a no-op where no GL library is found).
A software renderer (llvmpipe) rasterises on its worker threads only once commands are flushed:
flushing part-way through a frame lets them draw it while the CPU submits the rest."""


class PassTimer:
    """Wall time per render pass (ms, summed into `ms`), measured only while `enabled`: each pass
    then starts and ends with glFinish, so the GL work it queued counts in it. For profiling (the
    finishes serialise the frame), off by default."""

    def __init__(self, ctx) -> None:
        self.ctx = ctx
        self.enabled = False
        self.ms: dict[str, float] = {}
        self._name = ""
        self._t = 0.0

    def __call__(self, name: str) -> "PassTimer":
        self._name = name
        return self

    def __enter__(self) -> None:
        if self.enabled:
            self.ctx.finish()
            self._t = time.perf_counter()

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self.ctx.finish()
            self.ms[self._name] = self.ms.get(self._name, 0.0) + (time.perf_counter() - self._t) * 1e3



class UniformCache:
    """Sets a program's uniform only when its value changed (moderngl uniform writes cost Python
    time); one cache is shared by every pass that draws with the renderer's programs."""

    def __init__(self) -> None:
        self._values: dict = {}

    def set(self, prog, name: str, value) -> None:
        key = (prog.glo, name)
        if self._values.get(key) == value:
            return
        self._values[key] = value
        if isinstance(value, bytes):
            prog[name].write(value)
        else:
            prog[name].value = value


def set_masks(fbo, color: bool | None = None, depth: bool | None = None) -> None:
    """Set `fbo`'s write masks and re-bind it, so GL state follows even after a framebuffer blit."""
    if color is not None:
        fbo.color_mask = (color,) * 4
    if depth is not None:
        fbo.depth_mask = depth
    fbo.use()
