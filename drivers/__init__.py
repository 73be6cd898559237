"""Device drivers: sources chosen by URI, the ring buffer, raw recording and replay.

    from toolpuppet.drivers import RingBuffer, open_source
    drv = open_source("serial:///dev/ttyUSB0?protocol=witmotion"); ring = RingBuffer()
    drv.start(ring); ...; drv.close()
"""

from .base import Driver, SourceError, SourceStatus
from .ring import RingBuffer
from .sample import ToolSample
from .uri import open_source, parse_source_uri, register_scheme, schemes

__all__ = ["Driver", "RingBuffer", "SourceError", "SourceStatus", "ToolSample", "open_source",
           "parse_source_uri", "register_scheme", "schemes"]
