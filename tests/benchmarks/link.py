"""Link benchmark: XCP upload/download throughput against what the wire could carry.

Run:  python -m tests.benchmarks.link [--kib N] [--repeat R] [--json]

With wire time on (the transports spend the modelled time of every frame), it prints for
classic CAN at 1 Mbit/s, CAN FD at 1/5 Mbit/s (BRS) and SxI at 921600 baud the throughput of
UPLOAD (slave block mode) and DOWNLOAD (master block mode) as a fraction of the wire's
capacity for data: 7 data bytes per 8-byte classic frame at the bus's frame rate, 63 per
64-byte FD frame, and for SxI the packet bytes after the PID at the baud rate once header and
checksum are paid (10 bit times per byte). Then the unpaced throughput on python-can's virtual
bus (no wire time: the host's own speed).

The protocol's own ceilings are printed too, measured with the wire-time model itself: the
fraction the same transfers would reach if the wire never waited for the host, i.e. their
data over the wire time of every frame they put on it (commands, SET_MTA, responses, the
PID and count bytes of each packet, a last short frame). The host's share is the fraction
over the ceiling. ``--json`` prints ``{"links": [{"name", "upload_fraction",
"download_fraction", "upload_ceiling", "download_ceiling", ...}], "load": [1, 5, 15 min]}``.

The board is the in-memory test board of tests/protocol/fake_board.py behind the real slave
core, so the figures measure the link (codec, transports, pacing), not the firmware.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import time

from protocol.master import Master
from protocol.slave_core import SlaveConfig
from protocol.sxi import SxiFraming
from protocol.wire_time import WireTimeModel
from tests.protocol.fake_board import RAM_BASE, RAM_SIZE, FakeBoard
from tests.protocol.links import can_link, serial_link


def can_capacity(model: WireTimeModel, can_id: int, frame_bytes: int) -> float:
    """Data bytes/s the bus carries in back-to-back frames of ``frame_bytes`` (PID excluded),
    with the stuffing of random payloads."""
    times = [model.can_frame_time(can_id, os.urandom(frame_bytes)) for _ in range(2000)]
    return (frame_bytes - 1) / statistics.fmean(times)


def sxi_capacity(model: WireTimeModel, framing: SxiFraming, max_cto: int) -> float:
    """Data bytes/s of back-to-back MAX_CTO packets (PID excluded) after header/checksum."""
    frame = max_cto + framing.overhead(max_cto)
    return (max_cto - 1) / model.serial_time(frame)


def _wire_idle_time(transport) -> float:
    """Monotonic time at which the link's wire has carried everything handed to it."""
    pacer = getattr(transport, "pacer", None)
    now = time.monotonic()
    return max(now, pacer.free_at) if pacer is not None else now


def measure(link, n_bytes: int, repeat: int, transfers: int = 8
            ) -> tuple[float, float, float, float]:
    """Best-of-``repeat`` (upload, download) throughput, bytes/s, of ``transfers``
    back-to-back transfers of ``n_bytes``, timed from an idle wire until the wire has
    carried the last frame (frames may be handed over up to the pacer's lead early); and
    the wire time those transfers occupy, s (upload, download; 0 unpaced)."""
    board = FakeBoard()
    with link(board) as (transport, _slave):
        master = Master(transport)
        master.connect()
        data = os.urandom(n_bytes)
        pacer = getattr(transport, "pacer", None)
        up, down, up_wire, down_wire = [], [], [], []
        for _ in range(repeat):
            time.sleep(max(0.0, _wire_idle_time(transport) - time.monotonic()))
            busy0 = pacer.busy_s if pacer is not None else 0.0
            t0 = time.monotonic()
            for _ in range(transfers):
                master.download(RAM_BASE, data, verify=False)
            t1 = _wire_idle_time(transport)
            busy1 = pacer.busy_s if pacer is not None else 0.0
            time.sleep(max(0.0, t1 - time.monotonic()))
            t1 = time.monotonic()
            for _ in range(transfers):
                got = master.upload(RAM_BASE, n_bytes, verify=False)
            t2 = _wire_idle_time(transport)
            busy2 = pacer.busy_s if pacer is not None else 0.0
            if got != data or bytes(board.ram[:n_bytes]) != data:
                raise SystemExit("benchmark transfer was not bit-exact")
            down.append(transfers * n_bytes / (t1 - t0))
            up.append(transfers * n_bytes / (t2 - t1))
            down_wire.append(busy1 - busy0)
            up_wire.append(busy2 - busy1)
            time.sleep(max(0.0, t2 - time.monotonic()))
        master.disconnect()
    return max(up), max(down), min(up_wire), min(down_wire)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--kib", type=int, default=4, help="transfer size, KiB (<= 4)")
    parser.add_argument("--repeat", type=int, default=3, help="repetitions (best is kept)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    n = min(args.kib * 1024, RAM_SIZE)
    transfers = 8

    classic = WireTimeModel("can", 1_000_000)
    fd = WireTimeModel("canfd", 1_000_000, 5_000_000)
    sxi = WireTimeModel("sxi", 921_600)
    framing = SxiFraming()
    cases = [
        ("classic CAN 1 Mbit/s", lambda b: can_link(b, wire=classic),
         can_capacity(classic, 0x7F1, 8)),
        ("CAN FD 1/5 Mbit/s", lambda b: can_link(b, fd=True, wire=fd),
         can_capacity(fd, 0x7F1, 64)),
        ("SxI 921600 baud", lambda b: serial_link(b, wire=sxi, baudrate=921_600),
         sxi_capacity(sxi, framing, 255)),
    ]
    rows = []
    for name, link, capacity in cases:
        up, down, up_wire, down_wire = measure(link, n, args.repeat, transfers)
        ideal = transfers * n / capacity                 # the data alone, back to back
        rows.append({"name": name, "capacity_bytes_s": capacity,
                     "upload_bytes_s": up, "download_bytes_s": down,
                     "upload_fraction": up / capacity, "download_fraction": down / capacity,
                     "upload_ceiling": ideal / up_wire, "download_ceiling": ideal / down_wire})
    unpaced = []
    for name, link in [
        ("virtual classic CAN", lambda b: can_link(b)),
        ("virtual CAN FD", lambda b: can_link(b, fd=True)),
        ("in-memory SxI", lambda b: serial_link(b, config=SlaveConfig(max_cto=255))),
    ]:
        up, down, _, _ = measure(link, n, args.repeat, transfers)
        unpaced.append({"name": name, "upload_bytes_s": up, "download_bytes_s": down})
    load = list(os.getloadavg())
    if args.json:
        print(json.dumps({"transfer_bytes": n, "transfers": transfers, "repeat": args.repeat,
                          "load": load, "links": rows, "unpaced": unpaced}, indent=2))
        return
    print(f"{transfers} transfers of {n} bytes, best of {args.repeat}; wire time on; load "
          f"average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} ({os.cpu_count()} cores)")
    print(f"{'link':22s} {'capacity':>10s} {'upload':>17s} {'ceiling':>7s} "
          f"{'download':>17s} {'ceiling':>7s}")
    for r in rows:
        print(f"{r['name']:22s} {r['capacity_bytes_s'] / 1e3:6.1f} kB/s "
              f"{r['upload_bytes_s'] / 1e3:6.1f} kB/s {r['upload_fraction']:6.1%} "
              f"{r['upload_ceiling']:7.1%} {r['download_bytes_s'] / 1e3:6.1f} kB/s "
              f"{r['download_fraction']:6.1%} {r['download_ceiling']:7.1%}")
    print("unpaced (no wire time), python-can virtual bus / in-memory serial line:")
    for r in unpaced:
        print(f"{r['name']:22s} {'':>10s} {r['upload_bytes_s'] / 1e3:6.1f} kB/s "
              f"{'':14s} {r['download_bytes_s'] / 1e3:6.1f} kB/s")


if __name__ == "__main__":
    main()
