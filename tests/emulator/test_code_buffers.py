"""Recycled memory for recorded codes (emulator/code_buffers.py): reused only once nothing
holds any array or view of it, bounded, and invisible in the captures."""

import gc
import threading

import numpy as np
import pytest

from emulator import Drive, Scenario
from emulator import code_buffers as cb

N = 200_000            # 1.2 MB for three arrays: above MIN_BYTES, so pooled


@pytest.fixture(autouse=True)
def empty_pool(monkeypatch):
    monkeypatch.setattr(cb, "_pool", [])
    gc.collect()
    yield


def test_arrays_are_separate_writable_int16_rows_of_one_buffer():
    a, b, c = cb.code_arrays(N)
    for x in (a, b, c):
        assert x.dtype == np.int16 and x.shape == (N,) and x.flags.c_contiguous
        assert x.flags.writeable
    a[:], b[:], c[:] = 1, 2, 3
    assert (a == 1).all() and (b == 2).all() and (c == 3).all()     # no overlap
    small = cb.code_arrays(100)
    assert all(s.base is None for s in small)                     # np.empty below MIN_BYTES


def test_a_buffer_returns_only_when_its_last_array_or_view_is_gone():
    a, b, c = cb.code_arrays(N)
    view = c[5:10]
    del a, b, c
    gc.collect()
    assert cb.pooled_bytes() == 0                  # the view still holds the buffer
    view[:] = 7
    again = cb.code_arrays(N)                      # must not get the held buffer
    again[2][5:10] = -1
    assert (view == 7).all()
    del view
    gc.collect()
    assert cb.pooled_bytes() == 6 * N
    del again
    gc.collect()
    assert cb.pooled_bytes() == 2 * 6 * N
    cb.code_arrays(N)                              # taken from the pool, and given back
    gc.collect()
    assert cb.pooled_bytes() == 2 * 6 * N


def test_the_pool_keeps_at_most_its_budget(monkeypatch):
    monkeypatch.setattr(cb, "POOL_BYTES", 6 * N)
    first, second = cb.code_arrays(N), cb.code_arrays(N)
    del first, second
    gc.collect()
    assert cb.pooled_bytes() == 6 * N              # one kept, the other unmapped


def test_threads_never_share_a_buffer():
    errors = []

    def worker(value: int) -> None:
        for _ in range(20):
            arrays = cb.code_arrays(N)
            for x in arrays:
                x[:] = value
            if not all((x == value).all() for x in arrays):
                errors.append(value)

    threads = [threading.Thread(target=worker, args=(v,)) for v in range(1, 5)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == []


def test_a_live_capture_is_not_touched_by_the_runs_after_it():
    sc = Scenario.default()
    drive = Drive(sc)
    kept = drive.run(N, "regulate")
    snapshot = {k: v.copy() for k, v in kept.codes.items()}
    for _ in range(3):                             # dropped captures recycle their buffers
        drive.run(N, "regulate")
        gc.collect()
    assert cb.pooled_bytes() == 6 * N
    for key, codes in snapshot.items():
        assert np.array_equal(kept.codes[key], codes), key
    # and a recycled buffer gives the same codes as fresh memory
    a, b = Drive(sc), Drive(sc)
    fresh = a.run(N, "regulate").codes
    recycled = b.run(N, "regulate").codes
    for key in ("vm", "uf", "dac"):
        assert np.array_equal(fresh[key], recycled[key]), key
