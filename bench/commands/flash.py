"""``fineseek flash``: put a coefficient image on the board safely.

``fineseek flash IMAGE`` runs bench.flashing.flash: interlocks, RAM-page trial with a seek
test, the inactive flash bank, board and host CRC-32, the boot record (commit marker) last,
reset, re-verify, health check (reverting to the old bank if it fails); a link fault in any
step is resumed from the board's state read again. ``--ram-only`` stops after the RAM trial;
``--rollback`` switches back to the other valid bank (or undoes an interrupted attempt);
``--state`` only reports what the board holds. The embedded board keeps its flash between
commands (``--flash-file``, ``--reset-flash``; docs/flashing.md).
"""

from __future__ import annotations

import argparse
import json
import logging
from pathlib import Path
from typing import Any

from bench.connection import add_link_arguments
from bench.errors import UsageError

log = logging.getLogger(__name__)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "flash", help="trial a coefficient image on the RAM page, then commit it to flash",
        description="Check a coefficient image against the board and the plant (interlocks), "
                    "try it on the calibration RAM page with a seek test, and only if it passes "
                    "program the inactive flash bank, verify it (board BUILD_CHECKSUM and host "
                    "CRC-32), switch banks (the commit marker, written last), reset, re-verify "
                    "and run the seek test again (reverting to the old bank if it fails). "
                    "Before anything, the board's flash state is read and reported; an "
                    "interrupted earlier attempt is resumed by flashing the same image again "
                    "or undone with --rollback.")
    p.add_argument("image", nargs="?", type=Path, help="coefficient image (coefficients.img)")
    mode = p.add_mutually_exclusive_group()
    mode.add_argument("--ram-only", action="store_true",
                      help="stop after the RAM trial: flash untouched, the image runs until "
                           "the next reset")
    mode.add_argument("--rollback", action="store_true",
                      help="boot the other valid bank again (or undo an interrupted attempt)")
    mode.add_argument("--state", action="store_true",
                      help="only read and report the board's flash state")
    p.add_argument("--config", metavar="FILE", type=Path,
                   help="design configuration TOML: the plant for the stability and current "
                        "interlocks (default: the paper's DVD 12X design)")
    p.add_argument("--design", metavar="FILE", type=Path,
                   help="design.json the image came from (its k_c scales the plant; default: "
                        "design.json next to the image, if any)")
    p.add_argument("--k-c", type=float, default=None,
                   help="compensated gain K_c of the gain adjustment (overrides --design)")
    p.add_argument("--tracks", type=int, default=None,
                   help="tracks of the seek test and of the current interlock (default: the "
                        "configuration's [seek] tracks, 200)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    add_link_arguments(p)
    p.set_defaults(func=run)


def read_image(path: Path) -> bytes:
    """The image file's bytes, structurally valid (UsageError naming the problem)."""
    from protocol import image

    try:
        data = path.read_bytes()
    except OSError as exc:
        raise UsageError(f"image {path}: {exc.strerror or exc}") from None
    try:
        img = image.unpack(data)
    except image.ImageError as exc:
        raise UsageError(f"image {path}: not a valid coefficient image: {exc}") from None
    if len(data) != image.image_size(img.controller.fmt):
        raise UsageError(f"image {path}: {len(data)} bytes, a {img.controller.fmt.name} image "
                         f"is {image.image_size(img.controller.fmt)}")
    return data


def design_k_c(args: argparse.Namespace) -> float:
    """K_c for the interlocks' plant: --k-c, else design.json's k_c, else 1."""
    if args.k_c is not None:
        if not args.k_c > 0:
            raise UsageError(f"--k-c {args.k_c}: must be positive")
        return float(args.k_c)
    path = args.design
    if path is None and args.image is not None:
        beside = args.image.with_name("design.json")
        path = beside if beside.exists() else None
    if path is None:
        log.warning("no design.json and no --k-c: interlocks use the unscaled nominal plant")
        return 1.0
    try:
        k_c = json.loads(path.read_text())["k_c"]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise UsageError(f"design {path}: cannot read k_c ({exc})") from None
    if not isinstance(k_c, int | float) or not k_c > 0:
        raise UsageError(f"design {path}: k_c {k_c!r} is not a positive number")
    return float(k_c)


def _seek_test(cfg: Any, tracks: int | None, board: Any):
    """The bench's seek test (bench.seek_test, with the configuration's [seek] plan and
    limits) on ``board`` (the link's :class:`~bench.board_client.BoardClient`) as the flash
    procedure wants it."""
    import dataclasses

    from bench import seek_test
    from bench.flashing import SeekVerdict

    plan = seek_test.plan_from_config(cfg)
    if tracks is not None:
        plan = dataclasses.replace(plan, tracks=tracks)

    def seek(_master: Any) -> SeekVerdict:
        score, _ = seek_test.run_seek(board, plan)
        return seek_test.flash_verdict(score)

    return seek, plan


def _print(result: Any, as_json: bool, what: str) -> None:
    if as_json:
        out = {"action": what, **result.summary(), "steps": result.steps,
               "resumed": result.resumed, "reverted": result.reverted,
               "recoveries": list(result.recoveries),
               "found": result.found.as_dict(),
               "final": result.final.as_dict() if result.final else None,
               "seeks": [{"passed": s.passed, "message": s.message, **dict(s.data)}
                         for s in result.seeks]}
        print(json.dumps(out, indent=2))
        return
    print(f"found: {result.found.describe()}")
    if what == "ram-only":
        print(f"RAM trial passed: CRC 0x{result.crc32:08X} runs from the working page; flash "
              "untouched")
    else:
        print(f"{what}: bank {'?AB'[result.bank]} boots CRC 0x{result.crc32:08X}, verified "
              f"{'yes' if result.verified else 'no'}"
              + (f" (resumed: {result.resumed})" if result.resumed else "")
              + (f"; resumed after {len(result.recoveries)} link fault"
                 f"{'s' if len(result.recoveries) != 1 else ''}" if result.recoveries else ""))
    for s in result.seeks:
        print(f"  seek {'passed' if s.passed else 'FAILED'}: {s.message}")


def run(args: argparse.Namespace) -> int:
    from bench import flashing
    from bench.board_client import BoardClient
    from bench.connection import open_link
    from bench.seek_test import interlock_spec

    if not (args.rollback or args.state) and args.image is None:
        raise UsageError("flash: give an IMAGE (or --rollback / --state)")
    if (args.rollback or args.state) and args.image is not None:
        raise UsageError("flash: --rollback and --state take no IMAGE")
    data = read_image(args.image) if args.image is not None else None
    plant = cfg = None
    if data is not None:
        from bench.plan import load_config

        cfg = load_config(args.config)
        plant = cfg.plant.scaled(design_k_c(args))
    events: list[tuple[str, str]] = []

    def on_event(kind: str, message: str, _data: Any) -> None:
        events.append((kind, message))

    with open_link(args) as link:
        board = BoardClient(link.master)
        if args.state:
            state = flashing.read_state(link.master, board.identify())
            if args.json:
                print(json.dumps(state.as_dict(), indent=2))
            else:
                print(state.describe())
            return 0
        if args.rollback:
            result = flashing.rollback(link.master, on_event=on_event, reconnect=link.reconnect,
                                       ident=board.identify())
            _print(result, args.json, "rollback")
            return 0
        seek_test, plan = _seek_test(cfg, args.tracks, board)
        spec = interlock_spec(plan, link.master, cfg.implementation.current_limit_a)
        result = flashing.flash(link.master, data, seek_test,
                                ram_only=args.ram_only, plant=plant, seek=spec,
                                on_event=on_event, reconnect=link.reconnect,
                                ident=board.identify())
        _print(result, args.json, "ram-only" if args.ram_only else "flash")
    return 0
