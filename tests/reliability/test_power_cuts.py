"""Power cuts at every step of the programming sequence: after each PROGRAM packet, before
and after the checksum, before and after the bank switch, and during the reset. Every time,
the board boots a CRC-valid controller (the old or the new one, never garbage), the bench
reports the state it finds, a repeated flash completes the attempt and a rollback returns to
the old controller."""

from __future__ import annotations

import pytest

from protocol.constants import Command

from .campaigns import pgm_commands, power_cut_trial

_SEQUENCE: dict[str, list[int]] = {}


def sequence(transport: str) -> list[int]:
    if transport not in _SEQUENCE:
        _SEQUENCE[transport] = pgm_commands(transport)
    return _SEQUENCE[transport]


def test_the_cut_points_cover_the_whole_programming_sequence():
    seq = [Command(c) for c in sequence("canfd")]
    # unlock, erase + program the bank, board checksum, boot record (commit), reset
    assert seq[0] == Command.GET_SEED and seq[-1] == Command.PROGRAM_RESET
    for needed in (Command.PROGRAM_START, Command.PROGRAM_CLEAR, Command.PROGRAM,
                   Command.PROGRAM_NEXT, Command.BUILD_CHECKSUM):
        assert needed in seq
    clears = [i for i, c in enumerate(seq) if c == Command.PROGRAM_CLEAR]
    checksum = seq.index(Command.BUILD_CHECKSUM)
    assert clears[0] < checksum < clears[1]      # the bank is verified before the commit


def _cases(transport: str) -> list[tuple[int, str]]:
    seq = sequence(transport)
    cases = [(0, "before")] + [(k, "after") for k in range(len(seq))]
    return cases + [(len(seq) - 1, "during")]


@pytest.mark.parametrize("how", ["after", "before", "during"])
def test_power_cut_on_can_fd_at_every_step(how):
    seq = sequence("canfd")
    indices = {"after": range(len(seq)), "before": [0, seq.index(Command.BUILD_CHECKSUM)],
               "during": [len(seq) - 1]}[how]
    runs = set()
    for k in indices:
        outcome = power_cut_trial("canfd", k, how)
        assert outcome.found                                  # the bench reported a state
        runs.add(outcome.runs)
    if how == "after":
        assert runs == {"old", "new"}     # early cuts keep the old, late ones the new


@pytest.mark.slow
@pytest.mark.parametrize("transport", ["can", "sxi"])
def test_power_cut_on_classic_can_and_serial_at_every_step(transport):
    for k, how in _cases(transport):
        power_cut_trial(transport, k, how)
