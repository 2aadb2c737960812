"""``fineseek export RUN_DIR``: the files other tools read, from an existing run directory.

``--mdf`` every capture of ``session.mcap`` as MDF4 (``session.mf4``), ``--mat`` the design
(and the identified plant and the measured loop, when the run swept) as ``design.mat``,
``--hex`` the coefficient image as Intel HEX and S-records (``coefficients.hex``,
``coefficients.s19``) at the calibration address. Without any of them, everything the run
directory has the inputs for.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from bench.errors import UsageError

KINDS = ("mdf", "mat", "hex")


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "export", help="MDF4, .mat, Intel HEX and S-records from an existing run directory",
        description="Write the files other tools read from a run directory: every capture as "
                    "MDF4 for CANape, INCA or asammdf (raw codes with their linear conversions "
                    "and units), the design and identified plant as a MATLAB .mat file, and "
                    "the coefficient image as Intel HEX and Motorola S-records at the "
                    "calibration address.")
    p.add_argument("run_dir", metavar="RUN_DIR", type=Path, help="a run (or sweep) directory")
    p.add_argument("--mdf", action="store_true", help="session.mcap -> session.mf4")
    p.add_argument("--mat", action="store_true",
                   help="design.json (+ sweep.json) -> design.mat")
    p.add_argument("--hex", action="store_true",
                   help="coefficients.img -> coefficients.hex and coefficients.s19")
    p.add_argument("--address", metavar="ADDR", default=None,
                   help="address of the image in the HEX/S-record files (default: the "
                        "calibration address the run recorded, else the emulated board's)")
    p.add_argument("--out", metavar="DIR", type=Path, default=None,
                   help="where to write (default: RUN_DIR)")
    p.set_defaults(func=run)


def _need(path: Path, why: str) -> Path:
    if not path.is_file():
        raise UsageError(f"{path}: no such file ({why})")
    return path


def _address(args: argparse.Namespace, run_dir: Path) -> int:
    from bench.exchange import cal_address, metadata_address

    if args.address is not None:
        try:
            value = int(args.address, 0)
        except ValueError:
            raise UsageError(f"--address {args.address!r}: expected an integer such as "
                             "0x00010000") from None
        if not 0 <= value < 1 << 32:
            raise UsageError(f"--address {args.address}: outside the 32-bit range")
        return value
    mcap = run_dir / "session.mcap"
    recorded = metadata_address(mcap) if mcap.is_file() else None
    return cal_address() if recorded is None else recorded


def _design(run_dir: Path) -> dict:
    path = _need(run_dir / "design.json", "the run did not get to the design step")
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"{path}: not a readable design file ({exc})") from None
    if not isinstance(data, dict):
        raise UsageError(f"{path}: not a design (a JSON object)")
    return data


def _sweep_for_mat(run_dir: Path):
    """The measured loop and its identification from ``sweep.json`` (None, None without one);
    a file that is not a sweep record is a UsageError naming it."""
    sweep = run_dir / "sweep.json"
    if not sweep.is_file():
        return None, None
    from bench.sweep import identify_record
    from design.errors import DesignError

    try:
        record = json.loads(sweep.read_text(encoding="utf-8"))
        result, ident = identify_record(record)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise UsageError(f"{sweep}: not readable ({exc})") from None
    except (DesignError, KeyError, TypeError, ValueError, IndexError, AttributeError) as exc:
        raise UsageError(f"{sweep}: not a sweep record fineseek can read "
                         f"({type(exc).__name__}: {exc})") from None
    return result, ident


def export(run_dir: Path, kinds: tuple[str, ...], out_dir: Path,
           address: int | None = None) -> list[Path]:
    """Write the requested files; return their paths.

    Every input is read and checked, and the .mat file built in memory, before anything is
    written: a bad input is a UsageError naming it, and leaves ``out_dir`` as it was.
    """
    from bench import exchange

    written: list[Path] = []
    if "mdf" in kinds:
        _need(run_dir / "session.mcap", "the run recorded no captures")
    mat = image = None
    if "mat" in kinds:
        from design.designfile import DesignFileError

        design = _design(run_dir)
        result, ident = _sweep_for_mat(run_dir)
        try:
            mat = exchange.design_mat_bytes(design, identification=ident, sweep=result)
        except DesignFileError as exc:
            raise UsageError(f"{run_dir / 'design.json'}: {exc}") from None
    if "hex" in kinds:
        image = _need(run_dir / "coefficients.img",
                      "the run did not get to the flash step").read_bytes()
        from protocol import image as image_mod

        try:
            image_mod.unpack(image)
        except image_mod.ImageError as exc:
            raise UsageError(f"{run_dir / 'coefficients.img'}: {exc}") from None
    if "mdf" in kinds:
        written.append(exchange.mdf_from_recording(run_dir / "session.mcap",
                                                   out_dir / "session.mf4"))
    if mat is not None:
        from bench.files import write_output

        written.append(write_output(out_dir / "design.mat", mat))
    if image is not None:
        written += exchange.image_files(out_dir, image, address)
    return written


def run(args: argparse.Namespace) -> int:
    run_dir = args.run_dir
    if not run_dir.is_dir():
        raise UsageError(f"{run_dir}: no such run directory")
    out_dir = args.out or run_dir
    if not out_dir.is_dir():
        raise UsageError(f"--out {out_dir}: no such directory")
    kinds = tuple(k for k in KINDS if getattr(args, k))
    if not kinds:     # everything the directory has the inputs for
        have = {"mdf": "session.mcap", "mat": "design.json", "hex": "coefficients.img"}
        kinds = tuple(k for k in KINDS if (run_dir / have[k]).is_file())
        if not kinds:
            raise UsageError(f"{run_dir}: has no session.mcap, design.json or "
                             "coefficients.img to export")
    address = _address(args, run_dir) if "hex" in kinds else None
    written = export(run_dir, kinds, out_dir, address)
    if getattr(args, "json", False):
        print(json.dumps({"written": [str(p) for p in written],
                          "address": None if address is None else address}, indent=2))
    else:
        for p in written:
            print(p)
    return 0
