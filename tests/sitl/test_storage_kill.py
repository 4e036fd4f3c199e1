"""Storage that survives a kill: SIGKILLed SITL processes, every crash point of a write, corrupt blobs at boot.

- the process-level kill test (:func:`sitl.killtest.kill_test`): ``quadarm sitl`` killed at seeded
  random moments during parameter saves and mission writes, restarted on the same storage;
- the in-process crash points (:func:`sitl.killtest.crash_point_test`): every blob cut at every step
  of ``atomic_write_bytes``, exhaustively, and what a storage that is not atomic could leave
  (:func:`sitl.killtest.torn_blob_test`);
- boots on a flipped byte, a truncated, an empty and a wrong-version blob of each of the parameters,
  the mission, the fence and the signing key: defaults, a CRITICAL STATUSTEXT, no arming, no crash;
- the parameters' format of the previous build is still read, and rewritten in the current one.
"""

from __future__ import annotations

import os
import stat
import struct
import time
import zlib

import pytest

from fcu.copter import Copter
from fcu.hal import NullHal
from fcu.mavlink.signing import STORAGE_NAME as SIGNING_NAME
from fcu.mavlink.signing import encode_store
from fcu.mission.fence import FENCE_STORAGE_NAME
from fcu.mission.store import FORMAT_VERSION, decode_mission, encode_mission
from fcu.mission.store import STORAGE_NAME as MISSION_NAME
from fcu.params import (
    LEGACY_FORMAT_VERSION,
    PARAMS_FORMAT_VERSION,
    decode_params_blob,
    encode_params_blob,
)
from fcu.params import STORAGE_NAME as PARAMS_NAME
from fcu.status import SEV_CRITICAL
from quadarm_common import files
from sitl import killtest
from sitl.hal_sim import STORAGE_DELAY_ENV, FileStorage
from sitl.killtest import (
    SitlProcess,
    crash_point_test,
    fence_items,
    kill_test,
    mission_items,
    param_values,
    signing_key,
    torn_blob_test,
)

pytestmark = pytest.mark.sitl

KILL_RUNS = 20  # about 1.2 s each here (a process start, a read-back, the writes, the kill)
TICK_US = 2500


# ---------------------------------------------------------------------- the process-level kill test
def test_sigkill_during_writes_leaves_every_parameter_and_the_mission_old_or_new(tmp_path):
    result = kill_test(KILL_RUNS, seed=13, workdir=tmp_path)
    bad = [r for r in result["records"] if r["outcome"] in ("corrupted", "mixed") or r.get("boot_problems")]
    assert result["runs"] == KILL_RUNS
    assert result["corrupted"] == 0 and result["mixed"] == 0 and result["boot_mismatch"] == 0, bad
    assert result["old"] + result["new"] + result["between"] == KILL_RUNS
    # the window was real: some kills landed inside a write (its temporary file was on disk)
    assert result["mid_write"] >= 2, result["records"]


def test_a_corrupt_parameter_blob_on_disk_is_refused_by_the_sitl_process(tmp_path):
    storage = tmp_path / "storage"
    storage.mkdir()
    blob = bytearray(encode_params_blob("WPNAV_SPEED,777\n"))
    blob[-3] ^= 0x04  # one flipped bit in the body
    (storage / PARAMS_NAME).write_bytes(bytes(blob))
    sitl = SitlProcess(storage, tmp_path / "sitl.log", 0.0)
    try:
        assert sitl.read_params(["WPNAV_SPEED"]) == {"WPNAV_SPEED": 500.0}  # the default, not 777
        assert sitl.arm_probe() == "PreArm: stored params bad, check them and reboot"
    finally:
        sitl.close()
    assert (storage / PARAMS_NAME).read_bytes() == bytes(blob)  # left for a look; not overwritten


# ---------------------------------------------------------------------- crash points, exhaustively
def test_a_write_cut_at_every_step_leaves_the_old_or_the_new_blob_and_no_temporary_file(tmp_path):
    result = crash_point_test(tmp_path)
    steps = len(files.WRITE_STEPS)
    assert result["runs"] == 4 * steps
    assert result["corrupted"] == 0 and result["mixed"] == 0 and result["wrong_step"] == 0, result["points"]
    assert result["old"] == 4 * 3 and result["new"] == 4 * 2  # cut before the rename: old; after it: new
    assert result["stale_removed"] == 4 * 3  # the temporary file of each cut write is removed at the next boot
    for blob, points in result["points"].items():
        assert points == {"temp_created": 1, "temp_partial": 1, "temp_synced": 1, "replaced": 2, "done": 2}, blob


def test_a_blob_torn_or_cut_at_any_byte_is_refused_or_whole():
    result = torn_blob_test()
    assert result["mixed"] == 0
    assert result["runs"] == result["refused"] + result["old"] + result["new"]
    assert result["refused"] > 0.6 * result["runs"]


def test_every_single_bit_flip_of_every_blob_is_refused():
    reg = Copter(NullHal(), load_params=False).params
    blobs = [(encode_params_blob(reg.dumps()), lambda b: isinstance(decode_params_blob(b), str)),
             (encode_mission(mission_items(3)), lambda b: decode_mission(b)[1] is not None),
             (encode_store(signing_key(3), 12345), lambda b: isinstance(killtest.decode_store(b), str))]
    for blob, refused in blobs:
        assert not refused(blob)
        for i in range(len(blob)):
            bits = range(8) if i < 64 else (i % 8,)  # every bit of the headers, one a byte after them
            for bit in bits:
                bad = bytearray(blob)
                bad[i] ^= 1 << bit
                assert refused(bytes(bad)), (i, bit)


# ---------------------------------------------------------------------- corrupt blobs at boot
def _good_blobs() -> dict[str, bytes]:
    """Generation 5 of every blob, as the vehicle writes them."""
    hal = NullHal()
    c = Copter(hal)
    for name, value in param_values(5).items():
        c.params.set(name, value)
    c.params.save(hal)
    c.mission.replace(mission_items(5))
    c.polyfence.store.replace(fence_items(5))
    c.gcs.signing.state.set_key(signing_key(5), 5_000_000)
    c.gcs.signing.save()
    return {name: hal.storage_read(name) for name in (PARAMS_NAME, MISSION_NAME, FENCE_STORAGE_NAME, SIGNING_NAME)}


def _wrong_version(name: str, blob: bytes) -> bytes:
    """The blob claiming a format this firmware does not know, with its checksum made right for it."""
    if name == PARAMS_NAME:
        return blob.replace(b"#QAPM %d " % PARAMS_FORMAT_VERSION, b"#QAPM %d " % (PARAMS_FORMAT_VERSION + 1), 1)
    if name == SIGNING_NAME:
        body = blob[:4] + struct.pack("<H", 2) + blob[6:-4]
        return body + struct.pack("<I", zlib.crc32(body))
    return blob[:4] + struct.pack("<H", FORMAT_VERSION + 1) + blob[6:]  # the CRC covers the records


def _corrupt(name: str, blob: bytes, how: str) -> bytes:
    if how == "flipped byte":
        bad = bytearray(blob)
        bad[len(blob) * 2 // 3] ^= 0x5A
        return bytes(bad)
    if how == "truncated":
        return blob[: len(blob) - max(1, len(blob) // 5)]
    if how == "empty":
        return b""
    return _wrong_version(name, blob)


BLOB_NAMES = (PARAMS_NAME, MISSION_NAME, FENCE_STORAGE_NAME, SIGNING_NAME)
CORRUPTIONS = ("flipped byte", "truncated", "empty", "wrong version")
PREARM = {PARAMS_NAME: "PreArm: stored params bad, check them and reboot",
          MISSION_NAME: "PreArm: stored mission bad, upload it again",
          FENCE_STORAGE_NAME: "PreArm: stored fence bad, upload it again",
          SIGNING_NAME: "PreArm: signing key store bad, redo SETUP_SIGNING"}


@pytest.fixture(scope="module")
def good_blobs() -> dict[str, bytes]:
    return _good_blobs()


@pytest.mark.parametrize("how", CORRUPTIONS)
@pytest.mark.parametrize("name", BLOB_NAMES)
def test_a_bad_blob_boots_on_defaults_says_so_at_critical_and_refuses_to_arm(good_blobs, name, how):
    hal = NullHal(n_links=1)
    for other, blob in good_blobs.items():
        hal.storage_write(other, blob)
    bad = _corrupt(name, good_blobs[name], how)
    assert bad != good_blobs[name]
    hal.storage_write(name, bad)
    c = Copter(hal)  # never raises
    defaults = Copter(NullHal(), load_params=False)
    tracked = list(param_values(5))

    # that blob's content is not used at all; the others are
    params = {n: c.params.get(n) for n in tracked}
    assert params == ({n: defaults.params.get(n) for n in tracked} if name == PARAMS_NAME else param_values(5))
    assert (c.mission.items == ()) == (name == MISSION_NAME)
    assert (c.polyfence.store.items == ()) == (name == FENCE_STORAGE_NAME)
    assert c.gcs.signing.on == (name != SIGNING_NAME)

    # said at CRITICAL, kept among the problems, and the vehicle refuses to arm on it
    critical = [m.text for m in c.statustext.history if m.severity == SEV_CRITICAL]
    assert any(t.startswith(("Storage:", "Signing: key store bad")) for t in critical), critical
    assert all(len(t) <= 50 for t in critical)
    assert c.param_problems
    assert c.prearm_check() == (False, PREARM[name])
    faults = [f.blob for f in c.storage_faults()]
    assert faults == ([] if name == SIGNING_NAME else [name])

    # the loop runs on (and does not write the bad blob back on its own)
    for _ in range(800):  # 2 s
        c.tick()
        hal.t_us += TICK_US
    assert hal.storage_read(name) == bad
    assert c.prearm_check()[1] == PREARM[name]


@pytest.mark.parametrize("name", (PARAMS_NAME, MISSION_NAME, FENCE_STORAGE_NAME))
def test_the_fault_clears_when_the_operator_replaces_the_blob(good_blobs, name):
    hal = NullHal(n_links=1)
    hal.storage_write(name, _corrupt(name, good_blobs[name], "truncated"))
    c = Copter(hal)
    assert [f.blob for f in c.storage_faults()] == [name]
    if name == PARAMS_NAME:
        c.params.set("WPNAV_SPEED", 640)  # a set is saved as usual, but only a reboot (a good load) clears it
        for _ in range(500):
            c.tick()
            hal.t_us += TICK_US
        assert not isinstance(decode_params_blob(hal.storage_read(PARAMS_NAME)), str)
        assert c.storage_faults()
        c.request_reboot()
        assert c.params.get("WPNAV_SPEED") == 640
    elif name == MISSION_NAME:
        c.mission.replace(mission_items(7))
    else:
        c.polyfence.store.replace(fence_items(7))
    assert c.storage_faults() == []


def test_a_storage_that_cannot_be_read_boots_on_defaults_and_refuses_to_arm():
    class Broken(NullHal):
        def storage_read(self, name: str) -> bytes | None:
            raise OSError("flash gone")

    c = Copter(Broken(n_links=1))
    assert {f.blob for f in c.storage_faults()} == {PARAMS_NAME, MISSION_NAME, FENCE_STORAGE_NAME}
    assert not c.prearm_check()[0]


# ---------------------------------------------------------------------- the previous build's format
def test_the_previous_builds_parameter_text_is_read_and_rewritten_in_the_current_format():
    hal = NullHal()
    old = Copter(NullHal(), load_params=False).params
    for name, value in param_values(4).items():
        old.set(name, value)
    legacy = old.dumps().encode()  # what the previous build stored: the text alone, no header
    assert decode_params_blob(legacy) == (legacy.decode(), LEGACY_FORMAT_VERSION)
    hal.storage_write(PARAMS_NAME, legacy)
    c = Copter(hal)
    assert c.storage_faults() == [] and c.params.loaded_format == LEGACY_FORMAT_VERSION
    assert {n: c.params.get(n) for n in param_values(4)} == param_values(4)
    for _ in range(500):  # the 1 Hz save rewrites it with a header and a CRC
        c.tick()
        hal.t_us += TICK_US
    stored = hal.storage_read(PARAMS_NAME)
    assert stored.startswith(b"#QAPM 2 ") and decode_params_blob(stored)[1] == PARAMS_FORMAT_VERSION
    assert Copter(hal).params.loaded_format == PARAMS_FORMAT_VERSION


@pytest.mark.parametrize(("blob", "words"), [
    (b"WPNAV_SPEED,600\nRTL_AL", "cut short"),  # the previous build's text cut mid-line
    (b"WPNAV_SPEED,600\n\0\0\0\0\n", "damaged"),
    (b"WPNAV_SPEED,6\xff\xfe0\n", "UTF-8"),
    (b"#QAPM 2 16 0000abcd", "header cut"),
    (b"+QAPM 2 16 0000abcd\nWPNAV_SPEED,600\n", "header damaged"),
])
def test_a_damaged_legacy_or_header_blob_is_refused(blob, words):
    got = decode_params_blob(blob)
    assert isinstance(got, str) and words in got


def test_a_header_that_is_not_exactly_the_one_written_is_refused():
    body = next(b for b in (b"WPNAV_SPEED,%d\n" % v for v in range(600, 700)) if b"%08X" % zlib.crc32(b)
                != b"%08x" % zlib.crc32(b))  # a CRC with a hex letter in it
    n, crc = len(body), zlib.crc32(body)
    assert decode_params_blob(b"#QAPM 2 %d %08x\n" % (n, crc) + body) == (body.decode(), PARAMS_FORMAT_VERSION)
    for header in (b"#QAPM 2 %d %08X\n" % (n, crc), b"#QAPM 2 0%d %08x\n" % (n, crc),
                   b"#QAPM 2  %d %08x\n" % (n, crc), b"#QAPM 2 %d %08x \n" % (n, crc),
                   b"#QAPM 02 %d %08x\n" % (n, crc)):
        assert isinstance(decode_params_blob(header + body), str), header


# ---------------------------------------------------------------------- the file storage itself
def test_a_write_syncs_the_file_then_the_directory_after_the_rename(tmp_path, monkeypatch):
    synced: list[str] = []
    real_fsync = os.fsync

    def fsync(fd: int) -> None:
        synced.append("dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "file")
        real_fsync(fd)

    monkeypatch.setattr(os, "fsync", fsync)
    FileStorage(tmp_path).storage_write(MISSION_NAME, b"x" * 100)
    assert synced == ["file", "dir"]
    assert (tmp_path / MISSION_NAME).read_bytes() == b"x" * 100
    assert not files.stale_temp_files(tmp_path)


def test_the_storage_removes_what_cut_writes_left_and_nothing_else(tmp_path):
    (tmp_path / PARAMS_NAME).write_bytes(b"keep")
    (tmp_path / ".params.txt.ab12_x9z").write_bytes(b"half")  # mkstemp's form: a write that never renamed
    (tmp_path / ".hidden").write_bytes(b"not ours")
    store = FileStorage(tmp_path)
    assert store.stale_removed == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == [".hidden", PARAMS_NAME]


def test_the_delay_hook_is_only_there_when_asked_for(tmp_path, monkeypatch):
    monkeypatch.delenv(STORAGE_DELAY_ENV, raising=False)
    assert FileStorage(tmp_path).on_step is None  # the production path: one write, no hook
    for text in ("", "x", "nan", "-1", "1e9"):
        monkeypatch.setenv(STORAGE_DELAY_ENV, text)
        assert FileStorage(tmp_path).on_step is None, text
    monkeypatch.setenv(STORAGE_DELAY_ENV, "0.01")
    store = FileStorage(tmp_path)
    t0 = time.monotonic()
    store.storage_write("x.dat", b"12345")
    assert time.monotonic() - t0 >= 0.05 - 1e-3  # five steps of 10 ms
    assert store.storage_read("x.dat") == b"12345"
