"""Hostile input on every decoder: XCP packets on both sides, SxI framing, the coefficient
image, MCAP recordings, scenario and design TOML, disturbance and summary JSON. Each must
return or raise its package's typed error: no crash, no hang. The 1e5-case run is
``python -m tests.benchmarks.fuzz``."""

from __future__ import annotations

import random

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from .hostile import TARGETS, mutate, seeds

# decoders that let an untyped error escape (none now; kept for a reported regression)
KNOWN: dict[str, str] = {}


def _cases(name: str):
    pool = seeds()[name]
    mutated = st.builds(lambda s, i: mutate(random.Random(s), pool[i % len(pool)]),
                        st.integers(0, 2**32 - 1), st.integers(0, 7))
    return st.one_of(st.binary(max_size=256), mutated)


@pytest.mark.parametrize("name", [
    pytest.param(n, marks=pytest.mark.xfail(reason=KNOWN[n], strict=True)) if n in KNOWN else n
    for n in TARGETS])
def test_decoder_survives_hostile_input(name):
    target = TARGETS[name]

    @settings(max_examples=60, deadline=None, database=None,
              suppress_health_check=[HealthCheck.too_slow])
    @given(_cases(name))
    def run(data):
        target(data)

    run()


def test_the_valid_seeds_decode():
    """The mutation seeds are real inputs (else the fuzzing would only test the error path)."""
    from bench.recording import read_recording
    from protocol import image

    image.unpack(seeds()["coefficient_image"][0])
    assert read_recording(_write("seed.mcap", seeds()["mcap_recording"][0])) is not None


def _write(name: str, data: bytes):
    import tempfile
    from pathlib import Path

    path = Path(tempfile.mkdtemp()) / name
    path.write_bytes(data)
    return path
