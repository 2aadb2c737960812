"""One definition of the board's format and identity: what the board reports is the format the
design realizes in and the image packs, read once per connection."""

from __future__ import annotations

import dataclasses

import pytest

import boardspec
from bench.board_client import BoardClient, read_identity
from bench.flashing import flash
from design.fixedpoint import DEFAULT_BOARD, realize
from emulator.firmware import Firmware
from protocol import image
from protocol.dsp_format import DEFAULT_FORMAT, FixedPointController
from tests.reliability.faults import Rig, board_seek_test


def test_the_emulated_board_reports_the_format_design_and_protocol_default_to():
    fw = Firmware()
    try:
        ident = read_identity(fw.get)
    finally:
        fw.close()
    assert DEFAULT_BOARD == DEFAULT_FORMAT == boardspec.DEFAULT_BOARD
    # the full scales travel as float32: equal to what the design assumes, to float32
    assert ident.format == dataclasses.replace(
        DEFAULT_BOARD, vm_full_scale_m_s=ident.format.vm_full_scale_m_s)
    assert ident.format.vm_full_scale_m_s == pytest.approx(0.2, rel=1e-7)
    assert ident.to_dict()["dsp"]["name"] == "FSQ29-DF1"
    assert ident.to_dict()["loop_rate_hz"] == 500_000


def test_a_design_controller_packs_as_the_board_controller_with_the_same_integers():
    q = realize([], [0.5], 1.0, DEFAULT_BOARD).controller
    fixed = FixedPointController(q.sections, q.shifts, q.gain, DEFAULT_FORMAT)
    assert image.pack(q, 500_000) == image.pack(fixed, 500_000)


def test_an_image_read_against_a_board_carries_that_boards_converters_and_timing():
    board = dataclasses.replace(boardspec.DEFAULT_BOARD, adc_bits=14, loop_rate_hz=400_000.0)
    data = image.pack(FixedPointController.identity(board), board.loop_rate_hz)
    back = image.unpack(data, board, board.loop_rate_hz).controller
    assert back.fmt == board and back.fmt.adc_bits == 14
    other = dataclasses.replace(board, coef_frac=28)
    with pytest.raises(image.ImageError, match="coef_frac 29 \\(board: 28\\)"):
        image.unpack(data, other)


def test_the_flash_procedure_reads_the_identification_once_per_connection():
    with Rig("canfd") as rig:
        rig.master.connect()
        reads: list[str] = []
        inner = rig.master.read

        def counting(name, *a, **kw):
            reads.append(name)
            return inner(name, *a, **kw)

        rig.master.read = counting
        board = BoardClient(rig.master)
        ref = rig.firmware.controller()
        data = image.pack(FixedPointController(ref.sections, ref.shifts,
                                               round(ref.gain * 1.1), ref.fmt), 500_000)
        result = flash(rig.master, data, board_seek_test(), ident=board.identify())
        board.running_controller()
        assert result.verified
        assert reads.count("id_board") == 1 and reads.count("id_loop_rate") == 1


def test_a_repeated_setup_write_into_the_next_register_is_caught_and_undone():
    # XCP on CAN has no sequence counter: a duplicated DOWNLOAD runs again at the MTA the
    # first one left, writing the same bytes into the next register (the fault campaign saw
    # seek_tracks = 200 land in seek_peak_velocity, which the board then refused)
    with Rig("can") as rig:
        rig.master.connect()
        mm = rig.master.memory_map
        tracks = mm.item("seek_tracks")
        after = mm.items_in(tracks.end, tracks.size)
        assert after and after[0].access == "RW"
        inner = rig.master.write
        repeated = []

        def duplicating(name, value, *a, **kw):
            inner(name, value, *a, **kw)
            if name == "seek_tracks" and not repeated:      # the frame runs a second time
                repeated.append(name)
                rig.master.download(tracks.end, tracks.encode(value), verify=False)

        rig.master.write = duplicating
        board = BoardClient(rig.master)
        before = rig.master.read(after[0].name)
        cap = board.capture("seek", 2000, seek_tracks=200)
        assert repeated and cap.settings["seek_tracks"] == 200
        assert rig.master.read(after[0].name) == pytest.approx(before)
