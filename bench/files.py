"""Files the bench writes, written once and whole: the one atomic-write helper.

Every file of a run (summary, events, design and disturbance JSON, the coefficient image, the
figures, the MCAP recording, the report) goes through :class:`AtomicFile`: the bytes go to a
temporary file in the destination's directory, are flushed to disk, get the permissions of
an ordinary new file (``0666 & ~umask``, 0644 under the usual umask, not mkstemp's 0600),
and replace the destination with :func:`os.replace`, atomic on POSIX and Windows. A reader
sees the old file or the new one, never half of one; a failure leaves the old file as it was
and no temporary file behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import IO

__all__ = ["AtomicFile", "atomic_write", "default_file_mode", "write_output"]


def default_file_mode() -> int:
    """Permissions of a new file under the current umask (``0666 & ~umask``).

    Returns
    -------
    int
        E.g. ``0o644`` under the usual umask 022.
    """
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


class AtomicFile:
    """A file that appears at ``path`` only when :meth:`commit` is called.

    Parameters
    ----------
    path : path-like
        The destination. Its directory must exist.
    binary : bool
        Open the temporary file in binary (default) or text (UTF-8) mode.

    Attributes
    ----------
    path : pathlib.Path
        The destination.
    tmp : pathlib.Path
        The temporary file beside it (for writers that want a file name, e.g. matplotlib).
    stream : file object
        The open temporary file.

    Raises
    ------
    OSError
        When the temporary file cannot be created.

    Examples
    --------
    >>> with AtomicFile(tmp_path / "x.bin") as f:       # doctest: +SKIP
    ...     f.stream.write(b"data")
    """

    def __init__(self, path: str | os.PathLike[str], *, binary: bool = True) -> None:
        self.path = Path(path)
        fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.", suffix=".part",
                                   dir=self.path.parent)
        self.tmp = Path(tmp)
        self.stream: IO = os.fdopen(fd, "wb") if binary else os.fdopen(fd, "w", encoding="utf-8")
        self._done = False

    def commit(self) -> Path:
        """Flush to disk, set the permissions and move the file into place.

        Returns
        -------
        pathlib.Path
            The destination.
        """
        if self._done:
            return self.path
        try:
            if not self.stream.closed:
                self.stream.flush()
                os.fsync(self.stream.fileno())
                self.stream.close()
            os.chmod(self.tmp, default_file_mode())
            os.replace(self.tmp, self.path)
        except BaseException:
            self.discard()
            raise
        self._done = True
        return self.path

    def discard(self) -> None:
        """Drop the temporary file; the destination is left as it was."""
        self._done = True
        with contextlib.suppress(OSError):
            self.stream.close()
        with contextlib.suppress(OSError):
            self.tmp.unlink()

    def __enter__(self) -> AtomicFile:
        return self

    def __exit__(self, exc_type: object, exc: object, tb: object) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.discard()


def atomic_write(path: str | os.PathLike[str], data: bytes | str) -> Path:
    """Write ``data`` (bytes, or text as UTF-8) to ``path`` atomically (:class:`AtomicFile`).

    Parameters
    ----------
    path : path-like
        The destination; its directory must exist.
    data : bytes or str
        The whole content.

    Returns
    -------
    pathlib.Path
        The written path.
    """
    with AtomicFile(path, binary=isinstance(data, bytes | bytearray)) as f:
        f.stream.write(data)
    return f.path


def write_output(path: str | os.PathLike[str], data: bytes | str) -> Path:
    """:func:`atomic_write` for a file the operator named: a failure is one line.

    Raises
    ------
    bench.errors.UsageError
        The file cannot be written (no such directory, no permission): exit 2, and nothing
        half-written is left behind.
    """
    from bench.errors import UsageError

    try:
        return atomic_write(path, data)
    except OSError as exc:
        raise UsageError(f"{path}: cannot write: {exc.strerror or exc}") from None
