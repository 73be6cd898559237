"""Reading a file a user named (a profile, a learned model, a rig): refused with one clear line,
never a hang or an unbounded read, when it is not a plain readable file of a plausible size.

I/O note: this and `LearnedMap.load` are where core touches files; both are stdlib only.
"""

from __future__ import annotations

import errno
import os
import stat

from .errors import ConfigError

__all__ = ["read_input_file", "format_size"]

_KINDS = ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
          (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
          (stat.S_ISSOCK, "a socket"))


def format_size(n: int) -> str:
    """A byte count for a message: 512 bytes, 40 KiB, 3.7 MiB."""
    return f"{n / 2**20:.1f} MiB" if n >= 2**20 else f"{n / 2**10:.0f} KiB" if n >= 2**10 else f"{n} bytes"


def read_input_file(path: str | os.PathLike, *, limit: int, what: str = "file") -> bytes:
    """The bytes of the regular file at `path`, at most `limit` of them.

    Opened non-blocking, so a FIFO cannot hang the open; anything but a regular file (directory,
    FIFO, device such as /dev/zero, socket), an unreadable file or one larger than `limit` raises
    ConfigError(None, reason, file=path) naming `what` it should have been.
    """
    source = os.fspath(path)
    try:
        fd = os.open(source, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0))
    except FileNotFoundError:
        raise ConfigError(None, "file not found", file=source) from None
    except OSError as e:
        if e.errno == errno.EISDIR:
            raise ConfigError(None, f"is a directory, not a {what}", file=source) from None
        raise ConfigError(None, f"cannot open ({e.strerror or e})", file=source) from None
    try:
        st = os.fstat(fd)
        for test, kind in _KINDS:
            if test(st.st_mode):
                raise ConfigError(None, f"is {kind}, not a {what}", file=source)
        if st.st_size > limit:
            raise ConfigError(None, f"is {format_size(st.st_size)}; a {what} is at most {format_size(limit)}", file=source)
        os.set_blocking(fd, True)
        with os.fdopen(fd, "rb", closefd=True) as f:
            fd = -1
            data = f.read(limit + 1)  # the file may have grown since fstat
    except OSError as e:
        raise ConfigError(None, f"cannot read ({e.strerror or e})", file=source) from None
    finally:
        if fd >= 0:
            os.close(fd)
    if len(data) > limit:
        raise ConfigError(None, f"is over {format_size(limit)}, the most a {what} may be", file=source)
    return data
