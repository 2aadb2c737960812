"""Progress bars for the operator (tqdm on a terminal, nothing otherwise)."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterator
from contextlib import contextmanager

ProgressFn = Callable[[int, int], None]

_enabled = True


def set_enabled(on: bool) -> None:
    """Turn progress bars on or off for this process (``--json`` and non-terminals: off)."""
    global _enabled
    _enabled = bool(on)


def enabled() -> bool:
    return _enabled and sys.stderr.isatty()


@contextmanager
def disabled() -> Iterator[None]:
    """No progress bars inside the block (a campaign's drives: its own bar counts them)."""
    global _enabled
    before, _enabled = _enabled, False
    try:
        yield
    finally:
        _enabled = before


@contextmanager
def bar(description: str, unit: str = "B", scale: bool = True) -> Iterator[ProgressFn | None]:
    """A ``progress(done, total)`` callback drawing a bar on stderr, or None when disabled
    (``scale``: k/M prefixes, for bytes)."""
    if not enabled():
        yield None
        return
    from tqdm import tqdm

    with tqdm(desc=description, unit=unit, unit_scale=scale, leave=False,
              file=sys.stderr) as t:
        def update(done: int, total: int) -> None:
            if t.total != total:
                t.total = total
                t.refresh()
            t.update(done - t.n)

        yield update


@contextmanager
def spinner(description: str) -> Iterator[None]:
    """An indeterminate bar for work with no progress callback (the synthesis)."""
    if not enabled():
        yield
        return
    import threading
    import time

    from tqdm import tqdm

    stop = threading.Event()
    with tqdm(desc=description, bar_format="{desc} {elapsed}", leave=False,
              file=sys.stderr) as t:
        def tick() -> None:
            while not stop.wait(0.2):
                t.refresh()

        th = threading.Thread(target=tick, daemon=True)
        th.start()
        start = time.monotonic()
        try:
            yield
        finally:
            stop.set()
            th.join()
            t.set_postfix_str(f"{time.monotonic() - start:.1f} s")
