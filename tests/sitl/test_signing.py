"""MAVLink2 signing over real sockets: pymavlink clients, the ``quadarm`` tools and MAVProxy's ``signing`` module.

Two arrangements, as the other SITL tests have them:

- the lock-step bench (:class:`tests.sitl.mavclient.Bench`): pymavlink clients on loopback TCP,
  the vehicle stepped by the test thread, every deadline in simulated time — SETUP_SIGNING
  refused while armed, unsigned and wrongly signed commands ignored and counted, a replay
  refused, the key kept across a restart and never sent back;
- a ``quadarm sitl`` process (1× real time, so its signing timestamp keeps to the wall clock
  the ground stations sign with), against which the ``quadarm`` commands run in this process
  and MAVProxy runs as its own process, its console driven through pexpect as in
  ``test_mavproxy.py``: MAVProxy's ``signing setup PASSPHRASE`` and the quadarm tool with the
  same passphrase in a key file, then the tool's ``signing setup`` and MAVProxy's
  ``signing key PASSPHRASE``.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from fcu.mavlink.signing import STORAGE_NAME, decode_store
from gcs_tools.signing import passphrase_to_key, signing_timestamp_now
from sitl.server import SitlOptions
from tests.sitl.mavclient import MAV, Bench, Gcs
from tests.sitl.test_gcs_cli import quadarm, sitl_process

pytestmark = pytest.mark.sitl

KEY = bytes.fromhex("5f0c1a2b3c4d5e6f708192a3b4c5d6e7f8091a2b3c4d5e6f7081920a1b2c3d4e")
OTHER_KEY = bytes(range(40, 72))
PREARM = MAV.MAV_SYS_STATUS_PREARM_CHECK
ARM = MAV.MAV_CMD_COMPONENT_ARM_DISARM
REQUEST = MAV.MAV_CMD_REQUEST_MESSAGE
VERSION = MAV.MAVLINK_MSG_ID_AUTOPILOT_VERSION
FORCE = 21196
QUIET_S = 0.5  # simulated seconds in which an answer would certainly have come (they come within a tick)


def rigid(storage: Path) -> SitlOptions:
    return SitlOptions(vehicle="rigid", storage=storage, speedup=0.0)


def allow_radio(mav, msg_id: int) -> bool:
    return msg_id in (MAV.MAVLINK_MSG_ID_RADIO_STATUS, MAV.MAVLINK_MSG_ID_RADIO)


def sign(gcs: Gcs, key: bytes | None) -> None:
    """Sign what ``gcs`` sends with ``key`` and refuse unsigned frames from the vehicle (None: unsigned)."""
    if key is None:
        gcs.conn.disable_signing()
    else:
        gcs.conn.setup_signing(key, sign_outgoing=True, allow_unsigned_callback=allow_radio,
                               initial_timestamp=max(signing_timestamp_now(), gcs.conn.mav.signing.timestamp))


def setup_signing(gcs: Gcs, key: bytes) -> str:
    """SETUP_SIGNING from ``gcs`` (with its current signing); the vehicle's answer (STATUSTEXT)."""
    mark = gcs.mark()
    gcs.mav.setup_signing_send(1, 1, list(key), signing_timestamp_now())
    return gcs.wait("STATUSTEXT", lambda m: m.text.startswith("Signing: "), since=mark).msg.text


def no_answer(gcs: Gcs, command: int, since: int) -> bool:
    """No COMMAND_ACK of ``command`` after ``since`` within :data:`QUIET_S` of simulated time."""
    gcs.bench.run_for(QUIET_S)
    return not gcs.received("COMMAND_ACK", lambda m: m.command == command, since=since)


@pytest.fixture
def bench(tmp_path) -> Iterator[Bench]:
    b = Bench(rigid(tmp_path / "storage"))
    try:
        b.tcp("tcp")
        yield b
    finally:
        b.close()


# ---------------------------------------------------------------------- the lock-step bench
def test_setup_signing_is_refused_while_armed(bench, tmp_path):
    gcs = bench.clients[0]
    gcs.wait("SYS_STATUS", lambda m: m.onboard_control_sensors_health & PREARM, timeout_s=10.0)
    assert gcs.long(ARM, 1) == MAV.MAV_RESULT_ACCEPTED
    assert setup_signing(gcs, KEY) == "Signing: setup refused: armed"
    assert not bench.fcu.gcs.signing.on
    assert not (tmp_path / "storage" / STORAGE_NAME).exists()
    assert gcs.long(ARM, 0, FORCE) == MAV.MAV_RESULT_ACCEPTED  # unsigned still works: nothing changed
    assert setup_signing(gcs, KEY) == "Signing: on, key set"
    assert bench.fcu.gcs.signing.on


def test_unsigned_commands_are_ignored_and_counted_signed_ones_work(bench):
    gcs = bench.clients[0]
    assert setup_signing(gcs, KEY) == "Signing: on, key set"
    mark = gcs.command_long(REQUEST, VERSION)  # unsigned
    assert no_answer(gcs, REQUEST, mark)
    text = gcs.wait_text("unsigned msgs rejected", since=mark).msg
    assert text.text == "Signing: 1 unsigned msgs rejected (COMMAND_LONG)"
    counter = gcs.wait("NAMED_VALUE_INT", lambda m: m.name == "SGN_UNSIGN" and m.value >= 1, since=mark)
    assert counter.msg.value == bench.fcu.gcs.signing.counters.unsigned_rejected == 1

    sign(gcs, KEY)
    mark = gcs.mark()
    assert gcs.long(REQUEST, VERSION) == MAV.MAV_RESULT_ACCEPTED
    assert gcs.wait("AUTOPILOT_VERSION", since=mark).msg.get_signed()
    bench.run_for(1.0)
    after = gcs.inbox[mark:]
    assert after and all(rx.msg.get_signed() for rx in after if rx.type != "BAD_DATA")


def test_a_replayed_frame_and_a_wrong_key_are_refused(bench):
    gcs = bench.clients[0]
    setup_signing(gcs, KEY)
    sign(gcs, KEY)
    # one signed frame, built by an encoder of our own, sent twice: the second has the same timestamp
    s = gcs.conn.mav.signing
    enc = MAV.MAVLink(None, srcSystem=255, srcComponent=190)
    enc.signing.secret_key, enc.signing.sign_outgoing = KEY, True
    enc.signing.link_id, enc.signing.timestamp = 77, s.timestamp + 10
    frame = enc.command_long_encode(1, 1, REQUEST, 0, VERSION, 0, 0, 0, 0, 0, 0).pack(enc)
    mark = gcs.mark()
    gcs.conn.write(frame)
    gcs.ack(REQUEST, mark)
    counters = bench.fcu.gcs.signing.counters
    mark = gcs.mark()
    gcs.conn.write(frame)
    assert no_answer(gcs, REQUEST, mark) and counters.replayed == 1
    gcs.wait("NAMED_VALUE_INT", lambda m: m.name == "SGN_REPLAY" and m.value == 1, since=mark)

    wrong = bench.tcp("wrong")  # a second ground station with another key
    sign(wrong, OTHER_KEY)
    seen = gcs.mark()
    mark = wrong.command_long(REQUEST, VERSION)
    assert no_answer(wrong, REQUEST, mark) and counters.bad_signature >= 1
    gcs.wait_text("bad-signature msgs rejected", since=seen)
    assert gcs.long(REQUEST, VERSION) == MAV.MAV_RESULT_ACCEPTED  # the right key still works


def test_the_key_survives_a_restart_and_is_never_echoed(tmp_path):
    storage = tmp_path / "storage"
    bench = Bench(rigid(storage))
    try:
        gcs = bench.tcp()
        setup_signing(gcs, KEY)
        sign(gcs, KEY)
        params = gcs.mark()
        gcs.mav.param_request_list_send(1, 1)
        gcs.wait("PARAM_VALUE", lambda m: m.param_index == m.param_count - 1, since=params, timeout_s=5.0)
        wire = b"".join(bytes(rx.msg.get_msgbuf()) for rx in gcs.inbox)
        assert KEY not in wire  # nothing the vehicle sent holds it, the parameter list included
        assert "SIGN_SETUP_CHAN" in {rx.msg.param_id for rx in gcs.received("PARAM_VALUE")}
    finally:
        bench.close()
    assert decode_store((storage / STORAGE_NAME).read_bytes())[0] == KEY
    assert all(KEY not in p.read_bytes() and KEY.hex() not in p.read_bytes().decode("latin-1")
               for p in storage.iterdir() if p.name != STORAGE_NAME)
    again = Bench(rigid(storage))  # a new vehicle on the same storage
    try:
        gcs = again.tcp()
        assert again.fcu.gcs.signing.on
        mark = gcs.command_long(REQUEST, VERSION)
        assert no_answer(gcs, REQUEST, mark)
        sign(gcs, KEY)
        # The simulated clock ran faster than the wall clock this client signs with, and after a restart a new
        # stream must be later than the stored timestamp: hear the vehicle once (which moves ours forward).
        gcs.wait("HEARTBEAT", lambda m: m.get_signed(), timeout_s=1.5)
        assert gcs.long(REQUEST, VERSION) == MAV.MAV_RESULT_ACCEPTED
        assert gcs.param_read("SIGN_SETUP_CHAN").param_value == -1
    finally:
        again.close()


# ---------------------------------------------------------------------- the quadarm tools and MAVProxy
MAVPROXY = Path(sys.executable).with_name("mavproxy.py")
CONSOLE_TIMEOUT_S = 30.0  # wall: MAVProxy's start and one console command's answer
PASS_1 = "quadarm-signing-test-1"
PASS_2 = "quadarm-signing-test-2"


class Console:
    """MAVProxy's console through pexpect; every wait bounded in wall-clock time."""

    def __init__(self, child, pexpect) -> None:
        self.child = child
        self.pexpect = pexpect

    def expect(self, pattern: str, timeout_s: float = CONSOLE_TIMEOUT_S) -> None:
        try:
            self.child.expect(pattern, timeout=timeout_s)
        except (self.pexpect.TIMEOUT, self.pexpect.EOF):
            pytest.fail(f"MAVProxy printed no {pattern!r} within {timeout_s:g} s:\n{self.child.before[-2000:]}")

    def run(self, command: str, *patterns: str) -> None:
        self.child.sendline(command)
        for p in patterns:
            self.expect(p)


@contextlib.contextmanager
def mavproxy(work: Path, port: int) -> Iterator[Console]:
    pexpect = pytest.importorskip("pexpect", reason="pexpect is not installed (pip install -e '.[test]')")
    if not MAVPROXY.exists():
        pytest.skip(f"{MAVPROXY} is missing: MAVProxy is not installed (pip install -e '.[test]')")
    state = work / "mavproxy-state"
    state.mkdir()
    env = {**os.environ, "HOME": str(work), "TERM": "dumb"}  # MAVProxy's settings stay in the test's folder
    args = [str(MAVPROXY), f"--master=tcp:127.0.0.1:{port}", "--source-system=255", f"--state-basedir={state}",
            "--default-modules=param,signing"]
    child = pexpect.spawn(sys.executable, args, cwd=str(work), env=env, encoding="utf-8", codec_errors="replace",
                          timeout=CONSOLE_TIMEOUT_S, dimensions=(50, 200))
    try:
        yield Console(child, pexpect)
    finally:
        with contextlib.suppress(OSError, pexpect.ExceptionPexpect):
            child.sendline("exit")
            child.expect(pexpect.EOF, timeout=5)
        child.close(force=True)


def key_file(path: Path, passphrase: str) -> Path:
    path.write_text(passphrase + "\n")
    return path


def params_get(capsys, endpoint: str, *names: str, key: Path | None = None, timeout: str = "10"):
    extra = ["--signing-key", str(key)] if key is not None else []
    return quadarm(capsys, "params", "get", *names, "--connect", endpoint, "--timeout", timeout, *extra)


def param_values(out: str) -> dict[str, float]:
    return {m.group(1): float(m.group(2)) for m in re.finditer(r"^(\S+)\s+(\S+)$", out, re.MULTILINE)}


def test_quadarm_tools_and_mavproxy_sign_against_the_vehicle(capsys, tmp_path):
    k1 = key_file(tmp_path / "one.key", PASS_1)
    k2 = key_file(tmp_path / "two.key", PASS_2)
    wrong = tmp_path / "wrong.key"
    wrong.write_bytes(OTHER_KEY)
    with sitl_process(tmp_path, "rigid", speedup=1.0) as sitl:
        ep = sitl["tcp"]
        port = int(ep.rsplit(":", 1)[1])
        with mavproxy(tmp_path, port) as console:
            console.expect(r"Received \d+ parameters")  # unsigned, as every vehicle starts
            # MAVProxy puts its passphrase's key on the vehicle ...
            console.run(f"signing setup {PASS_1}", "Sent secret_key", "Setup signing key")
            # ... and the quadarm tool with the same passphrase in a key file reads parameters through it
            rc, out, err = params_get(capsys, ep, "SYSID_THISMAV", "SIGN_SETUP_CHAN", key=k1)
            assert rc == 0, err
            assert param_values(out) == {"SYSID_THISMAV": 1.0, "SIGN_SETUP_CHAN": -1.0}
            # without a key it is told why it gets no answers; with another key why it hears nothing
            rc, _, err = params_get(capsys, ep, "SYSID_THISMAV", timeout="1.5")
            assert rc == 1 and "give --signing-key FILE" in err, err
            rc, _, err = params_get(capsys, ep, "SYSID_THISMAV", key=wrong, timeout="1.5")
            assert rc == 1 and "passed the signature check" in err, err

            # the tool changes the key (signing the request with the current one); MAVProxy follows with
            # `signing key`, and a parameter it sets is on the vehicle, as the tool reads it back
            rc, out, err = quadarm(capsys, "signing", "setup", "--key", str(k2), "--signing-key", str(k1),
                                   "--connect", ep)
            assert rc == 0 and "Signing: on, key set" in out, err
            console.run(f"signing key {PASS_2}", "Setup signing key")
            console.run("param set WPNAV_SPEED 432")
            deadline = time.monotonic() + CONSOLE_TIMEOUT_S
            while True:
                rc, out, err = params_get(capsys, ep, "WPNAV_SPEED", key=k2)
                assert rc == 0, err
                if param_values(out)["WPNAV_SPEED"] == 432.0 or time.monotonic() > deadline:
                    break
                time.sleep(0.3)
            assert param_values(out)["WPNAV_SPEED"] == 432.0

        # signing off, from the tool: unsigned ground stations are heard again
        rc, out, err = quadarm(capsys, "signing", "off", "--signing-key", str(k2), "--connect", ep)
        assert rc == 0 and "signing off" in out, err
        rc, out, err = params_get(capsys, ep, "WPNAV_SPEED")
        assert rc == 0 and param_values(out)["WPNAV_SPEED"] == 432.0, err
    stored = decode_store((tmp_path / "storage" / STORAGE_NAME).read_bytes())
    assert stored[0] == bytes(32)  # the all-zero key: off
    assert passphrase_to_key(PASS_1) != passphrase_to_key(PASS_2)


def test_a_missing_or_wrong_size_key_file_is_exit_2_before_connecting(capsys, tmp_path):
    dead = "tcp:127.0.0.1:9"  # nothing is contacted: the key file is read first
    rc, _, err = params_get(capsys, dead, "SYSID_THISMAV", key=tmp_path / "missing.key")
    assert rc == 2 and "missing.key does not exist" in err and "32 raw bytes" in err
    short = tmp_path / "short.key"
    short.write_bytes(bytes(range(200, 231)))  # 31 bytes of binary
    rc, _, err = quadarm(capsys, "signing", "setup", "--key", str(short), "--connect", dead)
    assert rc == 2 and "short.key is 31 bytes" in err
    rc, _, err = quadarm(capsys, "arm", "--signing-key", str(short), "--connect", dead)
    assert rc == 2 and "32 raw bytes" in err
