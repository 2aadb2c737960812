"""The plugs of a bench run: the board link and the session recording, each owning its lifetime.

A :class:`~bench.steps.Plug` is set up by the session before the first step and torn down
after the last (OpenHTF's plugs). :class:`LinkPlug` opens the link the command line names
(:func:`bench.connection.open_link`) and holds the one :class:`~bench.board_client.BoardClient`
of the connection, so the board's identification is read once; :class:`RecordingPlug` writes
``session.mcap`` and attaches the run's JSON files when it closes.
"""

from __future__ import annotations

import argparse
from collections.abc import Callable, Mapping, Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from bench.steps import Plug

__all__ = ["LinkPlug", "RecordingPlug"]


class LinkPlug(Plug):
    """The board link of a run and its board client.

    Parameters
    ----------
    args : argparse.Namespace
        The link options (:func:`bench.connection.add_link_arguments`).

    Attributes
    ----------
    link : bench.connection.Link
        The connected link (after :meth:`setup`).
    board : bench.board_client.BoardClient
        The connection's board client: every step, and the flash procedure, use this one.
    """

    def __init__(self, args: argparse.Namespace) -> None:
        self._args = args
        self._stack: ExitStack | None = None
        self.link: Any = None
        self.board: Any = None

    def setup(self) -> None:
        """Open the link and connect (UsageError, LinkError as :func:`open_link` raises)."""
        from bench.board_client import BoardClient
        from bench.connection import open_link

        with ExitStack() as stack:
            self.link = stack.enter_context(open_link(self._args))
            self.board = BoardClient(self.link.master)
            self._stack = stack.pop_all()

    def teardown(self) -> None:
        """Disconnect and close the link (and stop the embedded board)."""
        stack, self._stack = self._stack, None
        if stack is not None:
            stack.close()


class RecordingPlug(Plug):
    """The session recording (``session.mcap``) of a run.

    Parameters
    ----------
    path : pathlib.Path
        The recording; written whole when the plug is torn down.
    metadata : callable
        ``metadata() -> {name: {key: value}}``, the metadata records written at set-up (called
        then, so that it can name what earlier plugs opened).
    attachments : sequence of pathlib.Path
        Files attached (as JSON) when the plug is torn down, those that exist then.
    board_time : callable, optional
        ``board_time() -> float``: the board time the bench last saw, s (the link plug's
        :attr:`bench.board_client.BoardClient.board_time_s`); events on ``/log`` are stamped
        with it, the recording's one time base (:mod:`bench.recording`). Default: the latest
        time already in the recording.
    layout : bool
        Write a Foxglove layout of the recording's captures beside it
        (:data:`bench.recording.LAYOUT_FILE`) when the plug is torn down.

    Attributes
    ----------
    recording : bench.recording.Recording or None
        The open recording (between :meth:`setup` and :meth:`teardown`).
    """

    def __init__(self, path: Path, metadata: Callable[[], Mapping[str, Mapping[str, Any]]],
                 attachments: Sequence[Path] = (),
                 board_time: Callable[[], float | None] | None = None,
                 layout: bool = True) -> None:
        self.path = Path(path)
        self._metadata = metadata
        self._attachments = tuple(attachments)
        self._board_time = board_time
        self._layout = layout
        self._pending: list[str] = []
        self.recording: Any = None

    def setup(self) -> None:
        """Create the recording and write its metadata (RecordingError if it cannot)."""
        from bench.recording import Recording

        self.recording = Recording(self.path)
        for name, data in self._metadata().items():
            self.recording.add_metadata(name, dict(data))

    def log_event(self, kind: str, message: str, _data: Any) -> None:
        """An ``on_event`` hook: the event on the recording's log channel, at the board time
        the bench last saw (never earlier than what the recording already holds)."""
        rec = self.recording
        if rec is None:
            return
        self._pending.append(f"[{kind}] {message}")
        t = self._board_time() if self._board_time is not None else rec.latest_time_s
        if t is not None:     # events before the board's clock is known wait for it
            self._flush(max(float(t), rec.latest_time_s))

    def _flush(self, time_s: float) -> None:
        for message in self._pending:
            self.recording.add_log(message, time_s=time_s)
        self._pending.clear()

    def teardown(self) -> None:
        """Attach the run's files and move the recording into place."""
        if self.recording is not None and self._pending:
            self._flush(self.recording.latest_time_s)
        rec, self.recording = self.recording, None
        if rec is None:
            return
        try:
            for path in self._attachments:
                if path.is_file():
                    rec.add_attachment(path.name, path.read_bytes(), _media_type(path))
        except BaseException:
            rec.abort()
            raise
        rec.close()
        if self._layout:
            from bench.recording import LAYOUT_FILE, write_layout

            write_layout(self.path.with_name(LAYOUT_FILE), rec.captures)


def _media_type(path: Path) -> str:
    return {".json": "application/json", ".mat": "application/x-matlab-data"}.get(
        path.suffix.lower(), "application/octet-stream")
