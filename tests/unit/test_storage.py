"""Parameters persist through the HAL's file storage, atomically."""

import os

import pytest

from gcs_tools.paramdoc import registry
from sitl.hal_sim import FileStorage


def test_parameters_round_trip_through_file_storage(tmp_path):
    store = FileStorage(tmp_path)
    reg = registry()
    reg.set("PSC_POSXY_P", 2.5)
    reg.set("ATC_RAT_RLL_I", 3.0)
    reg.save(store)
    fresh = registry()
    assert fresh.load(store) == []
    assert fresh.get("PSC_POSXY_P") == 2.5 and fresh.get("ATC_RAT_RLL_I") == 3.0


def test_a_failed_write_leaves_the_old_file_whole(tmp_path, monkeypatch):
    store = FileStorage(tmp_path)
    store.storage_write("params.txt", b"OLD,1\n")

    def broken_fsync(fd):
        raise OSError("disk full")

    monkeypatch.setattr(os, "fsync", broken_fsync)
    with pytest.raises(OSError, match="disk full"):
        store.storage_write("params.txt", b"NEW,2\n" * 1000)
    assert store.storage_read("params.txt") == b"OLD,1\n"
    assert [p.name for p in tmp_path.iterdir()] == ["params.txt"]  # no temporary file left behind
