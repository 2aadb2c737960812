"""The emulated board's flash kept in a file: banks A and B and the boot record outlive the
process, as a real board's do.

The file is a 4096-byte header (magic, the memory map's layout version, the flash segments'
names, addresses and sizes) followed by the segments' bytes, mapped into memory
(``mmap``, shared). Every erase and program the firmware makes is a store into that mapping:
the kernel holds it for the file from that instant, so a process killed with SIGKILL keeps
every byte it had written, and nothing it had not -- a block cut in the middle stays torn,
exactly as the power-cut model of the firmware says. After each erase or program the mapping
is also flushed (``msync``), so the file survives the host going down as well.

The file is created erased (all 0xFF) on first use, atomically (written aside, then
renamed). An exclusive advisory lock (``flock``) keeps two boards from sharing one flash; the
kernel releases it when its process dies, however it dies.
"""

from __future__ import annotations

import fcntl
import logging
import mmap
import os
import struct
from collections.abc import Sequence
from pathlib import Path

from emulator.errors import EmulatorError
from protocol.memory_map import Segment

__all__ = ["FlashFile", "FlashFileBusy", "FlashFileError", "HEADER_SIZE", "MAGIC"]

log = logging.getLogger(__name__)

MAGIC = b"FSFLASH1"
#: bytes before the first segment (the data starts on a page boundary)
HEADER_SIZE = 4096
_HEAD = struct.Struct("<8sII")          # magic, layout version, segment count
_ENTRY = struct.Struct("<16sII")        # name, address, size


class FlashFileError(EmulatorError):
    """A flash file that cannot be used: unreadable, foreign, made for another memory map, or
    in use by another board (:class:`FlashFileBusy`)."""


class FlashFileBusy(FlashFileError):
    """Another board (another process) holds the flash file."""


def _header(segments: Sequence[Segment], version: int) -> bytes:
    head = _HEAD.pack(MAGIC, version, len(segments))
    for seg in segments:
        head += _ENTRY.pack(seg.name.encode("ascii"), seg.address, seg.size)
    return head.ljust(HEADER_SIZE, b"\x00")


class FlashFile:
    """The board's flash segments in a file, mapped into memory.

    Parameters
    ----------
    path : str or Path
        The file; created erased if it does not exist (its directory too).
    segments : sequence of Segment
        The flash segments of the memory map, in order.
    layout_version : int
        The memory map's layout version (a file of another layout is refused).

    Raises
    ------
    FlashFileError
        The file cannot be created or opened, is not a flash file, was made for another
        memory map, or another board holds it.
    """

    def __init__(self, path: str | Path, segments: Sequence[Segment], layout_version: int) -> None:
        self.path = Path(path).expanduser()
        self.segments = tuple(segments)
        header = _header(self.segments, layout_version)
        self.size = HEADER_SIZE + sum(s.size for s in self.segments)
        if not self.path.exists():
            self._create(header)
        try:
            self._file = open(self.path, "r+b")  # noqa: SIM115 - held for the board's life
        except OSError as exc:
            raise FlashFileError(f"flash file {self.path}: {exc.strerror or exc}") from None
        try:
            fcntl.flock(self._file, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError:
            self._file.close()
            raise FlashFileBusy(f"flash file {self.path} is in use by another board") from None
        try:
            self._check(header)
            self._map = mmap.mmap(self._file.fileno(), self.size)
        except BaseException:
            self._file.close()
            raise
        self._views: dict[str, memoryview] = {}
        offset = HEADER_SIZE
        whole = memoryview(self._map)
        for seg in self.segments:
            self._views[seg.name] = whole[offset:offset + seg.size]
            offset += seg.size
        self._whole = whole
        log.info("flash kept in %s", self.path)

    def _create(self, header: bytes) -> None:
        tmp = self.path.with_name(self.path.name + f".new-{os.getpid()}")
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with open(tmp, "wb") as f:
                f.write(header)
                f.write(b"\xff" * (self.size - HEADER_SIZE))
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise FlashFileError(f"flash file {self.path}: cannot create it: "
                                 f"{exc.strerror or exc}") from None
        log.info("new erased flash file %s", self.path)

    def _check(self, header: bytes) -> None:
        self._file.seek(0)
        head = self._file.read(HEADER_SIZE)
        actual = os.fstat(self._file.fileno()).st_size
        if len(head) < _HEAD.size or head[:8] != MAGIC:
            raise FlashFileError(f"flash file {self.path}: not a fineseek flash file")
        if head != header or actual != self.size:
            raise FlashFileError(f"flash file {self.path}: made for another memory map or "
                                 f"damaged ({actual} bytes, expected {self.size}); remove it "
                                 "or choose another")

    def view(self, name: str) -> memoryview:
        """The bytes of segment ``name``, writable; a store into it reaches the file."""
        return self._views[name]

    def flush(self) -> None:
        """Push what was written to the file (``msync``)."""
        self._map.flush()

    def close(self) -> dict[str, bytearray]:
        """Flush, unmap and unlock; returns a copy of the segments (for a firmware that is
        still asked about its memory after it stopped)."""
        copy = {name: bytearray(v) for name, v in self._views.items()}
        if not self._map.closed:
            self._map.flush()
            for v in self._views.values():
                v.release()
            self._whole.release()
            self._map.close()
            self._file.close()
        return copy

    @staticmethod
    def remove(path: str | Path) -> bool:
        """Delete the flash file at ``path`` (a factory-fresh board next time); True if there
        was one.

        Raises
        ------
        FlashFileError
            Another board holds it, or it cannot be removed.
        """
        p = Path(path).expanduser()
        if not p.exists():
            return False
        try:
            with open(p, "r+b") as f:
                try:
                    fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
                except OSError:
                    raise FlashFileBusy(f"flash file {p} is in use by another board") from None
                p.unlink()
        except OSError as exc:
            raise FlashFileError(f"flash file {p}: cannot remove it: {exc.strerror or exc}") \
                from None
        return True
