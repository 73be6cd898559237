"""A stable name for an emulator's pty (e.g. /tmp/imu0 → /dev/pts/7), as udev gives a real device."""

from __future__ import annotations

import os


def point_link(link: str, target: str) -> None:
    """Make `link` a symlink to `target`, replacing any old one atomically (a reader never sees it
    missing while the emulator re-plugs)."""
    tmp = link + ".tmp"
    if os.path.lexists(tmp):
        os.unlink(tmp)
    os.symlink(target, tmp)
    os.replace(tmp, link)


def remove_link(link: str | None) -> None:
    """Remove `link` if there is one (the device is unplugged)."""
    if link and os.path.lexists(link):
        os.unlink(link)
