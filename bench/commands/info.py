"""``fineseek info``: what the board is and what it runs (identification, firmware, active
bank, the controller read back from the board, status)."""

from __future__ import annotations

import argparse
import json

from bench.connection import add_link_arguments
from bench.units import MM_PER_M


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("info", help="identify the board and read back its controller",
                       description="Connect, read the identification block, the boot record, "
                                   "the status registers and the controller the loop runs "
                                   "(decoded from the calibration page, never assumed).")
    add_link_arguments(p)
    p.set_defaults(func=run)


def collect(board) -> dict:
    """Everything ``info`` reports, as plain data."""
    ident = board.identify()
    running = board.running_controller()
    c = running.controller
    return {"identification": ident.to_dict(), "status": board.status(),
            "controller": {"source": running.source, "ecu_page": running.ecu_page,
                           "crc32": running.crc32, "loop_rate_hz": running.loop_rate_hz,
                           "sections": c.sections.tolist(), "shifts": c.shifts.tolist(),
                           "gain": c.gain, "float_sos": c.sos_code().tolist()}}


def run(args: argparse.Namespace) -> int:
    from bench.board_client import BoardClient
    from bench.connection import open_link

    with open_link(args) as link:
        data = collect(BoardClient(link.master))
        data["link"] = link.description
    if getattr(args, "json", False):
        print(json.dumps(data, indent=2))
        return 0
    i, s, c = data["identification"], data["status"], data["controller"]
    print(f"board       {i['board']}, firmware {i['firmware']} ({data['link']})")
    print(f"converters  {i['adc_bits']}-bit ADCs, "
          f"v_m +-{i['vm_full_scale_m_s'] * MM_PER_M:.0f} mm/s, "
          f"u_f +-{i['uf_full_scale_v']:.3f} V, {i['dac_bits']}-bit DAC")
    print(f"loop        {i['loop_rate_hz']:.0f} Hz, delay {i['delay_ticks']} tick(s), "
          f"format {i['dsp']['name']} (Q{i['dsp']['coef_bits'] - i['dsp']['coef_frac'] - 1}."
          f"{i['dsp']['coef_frac']}, {i['dsp']['max_sections']} sections)")
    print(f"flash       boot record selects {s['active_bank'] or 'nothing (erased)'}; "
          f"booted from {s['boot_source']} (boot #{s['boot_count']})")
    print(f"controller  from {c['source']} (page {c['ecu_page']}), CRC-32 {c['crc32']:08X}, "
          f"gain register {c['gain']}")
    for k, row in enumerate(c["float_sos"]):
        b, a = row[:3], row[4:]
        print(f"  section {k}: b = [{b[0]:+.6g} {b[1]:+.6g} {b[2]:+.6g}]  "
              f"a = [1 {a[0]:+.9f} {a[1]:+.9f}]")
    print(f"status      capture {s['capture_status']}, {s['capture_count']} captures, "
          f"board time {s['board_time']:.3f} s")
    return 0
