"""CAN adapter options the python-can way: its own parsers for bit timing, filters and bus
keyword arguments reach ``can.Bus``; config-file contexts; XCP's filter joins the caller's;
the virtual bus is refused for a link to another process."""

from __future__ import annotations

import can
import pytest

from bench import connection
from bench.cli import build_parser, main
from protocol.can_transport import CanIds, CanTransport


def _args(*argv):
    return build_parser().parse_args(["info", *argv])


def test_python_can_parsers_quietly(capsys):
    args = _args("--can", "pcan:PCAN_USBBUS1", "--timing", "f_clock=8000000", "tseg1=5",
                 "tseg2=2", "sjw=2", "brp=2", "nof_samples=1", "--filter", "100:7FC", "200~7F0",
                 "--bus-kwargs", "app_name=Bench", "f_clock_mhz=80")
    assert isinstance(args.can_timing, can.BitTiming)
    assert args.can_timing.bitrate == 500_000 and args.can_timing.sample_point == 75.0
    assert args.can_filters[0] == {"can_id": 0x100, "can_mask": 0x7FC}
    assert args.bus_kwargs == {"app_name": "Bench", "f_clock_mhz": 80}
    assert capsys.readouterr().out == ""          # python-can's actions print; ours do not


def test_fd_timing_with_sample_points():
    args = _args("--can", "pcan:PCAN_USBBUS1", "--fd", "--timing", "f_clock=80000000",
                 "nom_brp=1", "nom_tseg1=119", "nom_tseg2=40", "nom_sjw=40", "data_brp=1",
                 "data_tseg1=29", "data_tseg2=10", "data_sjw=10")
    assert isinstance(args.can_timing, can.BitTimingFd)
    assert args.can_timing.nom_sample_point == 75.0 and args.can_timing.data_sample_point == 75.0


def test_the_options_reach_the_bus(monkeypatch):
    seen = {}

    class Bus:
        channel_info = "fake"

        def __init__(self, **kw):
            seen.update(kw)

    monkeypatch.setattr(can, "Bus", Bus)
    args = _args("--can", "pcan:PCAN_USBBUS1", "--fd", "--bitrate", "500000",
                 "--data-bitrate", "2000000", "--filter", "123:7FF",
                 "--bus-kwargs", "f_clock_mhz=80")
    connection.open_can_from_args(args, connection.link_settings(args))
    assert seen == {"interface": "pcan", "channel": "PCAN_USBBUS1", "fd": True,
                    "bitrate": 500_000, "data_bitrate": 2_000_000,
                    "can_filters": [{"can_id": 0x123, "can_mask": 0x7FF}], "f_clock_mhz": 80}
    seen.clear()
    connection.open_can_bus("config:lab")
    assert seen == {"config_context": "lab"}


def test_config_file_context(tmp_path, monkeypatch, capsys):
    (tmp_path / ".canrc").write_text("[default]\ninterface = socketcan\nchannel = can7\n\n"
                                     "[bench]\ninterface = virtual\nchannel = bench7\n")
    monkeypatch.setenv("HOME", str(tmp_path))        # python-can reads ~/.canrc
    assert main(["info", "--can", "config:bench"]) == 2
    err = capsys.readouterr().err
    assert "opens python-can's virtual bus" in err and err.count("\n") == 1


def test_xcp_filter_joins_the_callers():
    mine = {"can_id": 0x100, "can_mask": 0x7FF, "extended": False}
    bus = can.Bus(interface="virtual", channel="filters-test", can_filters=[mine])
    try:
        CanTransport(bus, CanIds(0x7F0, 0x7F1))
        assert bus.filters == [mine, {"can_id": 0x7F1, "can_mask": 0x7FF, "extended": False}]
    finally:
        bus.shutdown()


@pytest.mark.parametrize("argv", [["emulate", "--can", "virtual:x"],
                                  ["run", "--can", "virtual:x", "--out", "unused"]])
def test_virtual_across_processes_refused(capsys, tmp_path, argv):
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "virtual bus lives inside one process" in err


@pytest.mark.parametrize("fd", [False, True])
def test_the_embedded_board_is_reached_over_the_in_process_bus_pair(fd):
    args = build_parser().parse_args(["info", "--fast", "--flash-file", ":memory:"]
                                     + (["--fd"] if fd else []))
    with connection.open_link(args) as link:
        bus = link.master.transport.bus
        assert type(bus).__name__ == "CanPairBus" and "in-process CAN" in link.description
        assert bus.protocol == (can.CanProtocol.CAN_FD if fd else can.CanProtocol.CAN_20)
        assert link.master.upload(0x0010_0000, 4096) == bytes(4096)  # a fresh capture buffer
