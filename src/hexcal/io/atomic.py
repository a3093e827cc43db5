"""Atomic output: write to a temporary file beside the target, then rename over it.

A reader never sees a half-written file, and an interrupted run (Ctrl-C) leaves the previous
file, or nothing, in place.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from ..errors import HexcalError

__all__ = ["atomic_write", "write_text", "write_bytes", "cannot_write"]


def cannot_write(path, exc: OSError) -> HexcalError:
    """The one-line error for an output that the system refuses (a file in the way of a folder,
    no permission, a full disk, ...)."""
    return HexcalError(f"{path}: cannot write ({exc.strerror or type(exc).__name__})")


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", **kwargs):
    """Context manager yielding a file object; on success it replaces ``path`` atomically. The new
    file gets the usual permissions (``0o666`` less the umask), not the temporary file's 0600."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
        os.fchmod(fd, 0o666 & ~_umask())
    except OSError as exc:
        raise cannot_write(path, exc) from None
    try:
        with os.fdopen(fd, mode, **kwargs) as f:
            yield f
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException as exc:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise cannot_write(path, exc) from None
        raise


def write_text(path, text: str) -> None:
    with atomic_write(path, "w", encoding="utf-8", newline="") as f:
        f.write(text)


def write_bytes(path, data: bytes) -> None:
    with atomic_write(path, "wb") as f:
        f.write(data)
