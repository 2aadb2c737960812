"""Vendor seed/key libraries (the CANape convention) through ctypes, against a small C
library compiled here; a board that checks keys with it unlocks a master that computes them
with it."""

import os

import pytest

from protocol.constants import Resource
from protocol.master import Master, Timeouts
from protocol.seed_key import KeyLibraryError, default_key_function, load_key_library
from tests.key_library import expected_key, key_library  # noqa: F401 - fixture
from tests.protocol.fake_board import FakeBoard
from tests.protocol.links import can_link


def test_library_computes_the_key(key_library):  # noqa: F811
    f = load_key_library(key_library)
    for resource in (Resource.CAL_PAG, Resource.PGM):
        seed = os.urandom(8)
        assert f(resource, seed) == expected_key(int(resource), seed)
    long_seed = os.urandom(200)
    assert f(Resource.PGM, long_seed) == expected_key(int(Resource.PGM), long_seed)


def test_refusal_and_bad_files(key_library, tmp_path):  # noqa: F811
    f = load_key_library(key_library)
    with pytest.raises(KeyLibraryError, match="refused the seed for DAQ"):
        f(Resource.DAQ, b"1234")
    with pytest.raises(KeyLibraryError, match="no such file"):
        load_key_library(tmp_path / "none.so")
    junk = tmp_path / "junk.so"
    junk.write_bytes(b"not a library")
    with pytest.raises(KeyLibraryError, match="cannot be loaded"):
        load_key_library(junk)


def test_unlock_with_the_library_on_both_ends(key_library):  # noqa: F811
    f = load_key_library(key_library)
    board = FakeBoard(key_function=f)
    timeouts = Timeouts(t1=0.3)
    with can_link(board) as (transport, _), Master(transport, key_function=f,
                                                   timeouts=timeouts) as m:
        assert not m.unlock(Resource.PGM) & Resource.PGM
    board = FakeBoard(key_function=f)
    with can_link(board) as (transport, _), Master(transport, key_function=default_key_function,
                                                   timeouts=timeouts) as m:
        with pytest.raises(Exception, match="rejected the key"):
            m.unlock(Resource.PGM)
