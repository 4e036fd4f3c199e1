"""Storage that survives a kill: a process-level kill test and an in-process crash-point test.

:func:`kill_test` starts ``quadarm sitl`` (its own process, TCP on 127.0.0.1, one storage folder for
every run), and in each run: reads back what the vehicle loaded, sets new values of a few parameters
(one burst of PARAM_SET) and uploads a new mission over MAVLink (pymavlink), and SIGKILLs the process
at a seeded random moment: either at a random time after the burst, or at a random instant inside a
blob write (a watcher sees the write's temporary file appear). The SITL's storage test hook
(``QUADARM_SITL_STORAGE_DELAY_S``, :data:`sitl.hal_sim.STORAGE_DELAY_ENV`) pauses at each step of
every write so that this window is real; the writes themselves are the production ones. After the
kill the blobs left on disk are decoded with the vehicle's own decoders, and the next run's process
boots on them: each parameter must hold its old or its new value, the mission must be the old one or
the new one item for item, no blob may be refused, and the vehicle must have loaded exactly what is on
disk (read back over MAVLink) without a storage fault (its arming check is asked).

:func:`crash_point_test` does the same without processes, exhaustively: for each blob (parameters,
mission, fence, signing key) it stops a write at every step of
:func:`quadarm_common.files.atomic_write_bytes` (empty temporary file, half-written one, synced
before the rename, renamed before the directory's fsync, done), keeps what a killed process would
leave on disk at that instant, and boots a vehicle (:class:`fcu.copter.Copter`) on it.

Both return counts, at least ``{"runs", "corrupted", "mixed", "old", "new"}``: ``corrupted`` runs
had a blob refused by its checksum or checks, ``mixed`` ones a parameter or mission that is neither
the old nor the new one (both must be 0); ``old`` / ``new`` runs found everything old / new, and
``between`` ones some of each (a parameter save and a mission write are separate blobs, so a kill
between them legitimately leaves the new parameters beside the old mission).

:func:`torn_blob_test` covers a storage that is not atomic: every cut and every torn mix of old and new
blob must be refused by its checksum, or be exactly the old or the new blob.

``python -m sitl.killtest --runs 20 --seed 1 --json`` prints the three results as one JSON line (exit
status 1 if any blob was corrupt or mixed).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import queue
import random
import shutil
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("MAVLINK20", "1")  # speak MAVLink 2 from the first byte (pymavlink reads this)

from pymavlink import mavutil  # after MAVLINK20 is set
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from fcu.hal import NullHal
from fcu.mavlink.signing import STORAGE_NAME as SIGNING_STORAGE_NAME
from fcu.mavlink.signing import decode_store
from fcu.mission.fence import FENCE_STORAGE_NAME, check_fence
from fcu.mission.items import MissionItem
from fcu.mission.store import STORAGE_NAME as MISSION_STORAGE_NAME
from fcu.mission.store import decode_mission
from fcu.params import STORAGE_NAME as PARAMS_STORAGE_NAME
from fcu.params import decode_params_blob
from quadarm_common.files import WRITE_STEPS, stale_temp_files
from sitl.hal_sim import STORAGE_DELAY_ENV, FileStorage

MAV = mavlink
ROOT = Path(__file__).resolve().parents[1]
LOOPBACK = "127.0.0.1"
START_WALL_S = 60.0  # the process imports PyBullet and builds its world before its start line
IO_WALL_S = 5.0  # a MAVLink exchange (read-back, upload) gives up after this long
STEP_DELAY_S = 0.02  # the storage hook's pause at each write step in the kill test (5 steps: 0.1 s a write)
KILL_WINDOW_S = 0.8  # "uniform" kills land this long after the burst at most (the writes take about 0.3 s)
HOME_LAT_E7, HOME_LON_E7, HOME_ALT_M = 473977240, 85455675, 488.0  # quadarm sitl's default home
BLOBS = (PARAMS_STORAGE_NAME, MISSION_STORAGE_NAME, FENCE_STORAGE_NAME, SIGNING_STORAGE_NAME)

# (name, base, modulus): generation g sets base + g % modulus (an integer, exact as a float32, always
# different from the default and from the neighbouring generations' values, inside the range).
TRACKED_PARAMS = (("WPNAV_SPEED", 600, 97), ("WPNAV_ACCEL", 100, 97), ("RTL_ALT", 3000, 97),
                  ("RTL_LOIT_TIME", 1000, 97), ("WPNAV_RADIUS", 300, 97), ("LAND_SPEED", 60, 97),
                  ("DISARM_DELAY", 20, 97))


# ---------------------------------------------------------------------- generations of content
def param_values(gen: int) -> dict[str, float]:
    """The tracked parameters' values of generation ``gen`` (≥ 1)."""
    return {name: float(base + gen % mod) for name, base, mod in TRACKED_PARAMS}


def mission_items(gen: int) -> list[MissionItem]:
    """Generation ``gen``'s mission: home, then 2 to 6 waypoints (positions and altitudes say ``gen``)."""
    items = [MissionItem(0, MAV.MAV_FRAME_GLOBAL, MAV.MAV_CMD_NAV_WAYPOINT, 0.0, 0.0, 0.0, 0.0,
                         HOME_LAT_E7, HOME_LON_E7, HOME_ALT_M)]
    for j in range(1, 3 + gen % 5):
        items.append(MissionItem(j, MAV.MAV_FRAME_GLOBAL_RELATIVE_ALT_INT, MAV.MAV_CMD_NAV_WAYPOINT,
                                 float(gen % 7), 0.0, 0.0, 0.0, HOME_LAT_E7 + 100 * gen + 10 * j,
                                 HOME_LON_E7 - 50 * gen + 10 * j, float(5 + gen % 40 + j)))
    return items


def fence_items(gen: int) -> list[MissionItem]:
    """Generation ``gen``'s fence: one inclusion circle about home (radius says ``gen``)."""
    return [MissionItem(0, MAV.MAV_FRAME_GLOBAL, MAV.MAV_CMD_NAV_FENCE_CIRCLE_INCLUSION, 100.0 + gen, 0.0, 0.0,
                        0.0, HOME_LAT_E7, HOME_LON_E7, 0.0)]


def signing_key(gen: int) -> bytes:
    """Generation ``gen``'s 32-byte signing key."""
    return bytes((gen * 37 + i) % 251 + 1 for i in range(32))


def _f32(x: float) -> float:
    return struct.unpack("<f", struct.pack("<f", x))[0]


def item_key(it: MissionItem) -> tuple:
    """What must survive of a mission item (float32 where MAVLink carries float32)."""
    return (it.frame, it.command, _f32(it.param1), _f32(it.param2), _f32(it.param3), _f32(it.param4),
            int(it.x), int(it.y), _f32(it.z))


def mission_key(items) -> tuple:
    return tuple(item_key(it) for it in items)


# ---------------------------------------------------------------------- what is on disk
@dataclass
class DiskState:
    """The blobs of a storage folder as the vehicle's decoders read them.

    faults: blob name → why it is refused. params: every stored ``NAME → value`` (None when there is
    no blob). mission: the stored items' :func:`mission_key` (None when refused; () when no blob).
    temp_files: names of the temporary files left by a cut write.
    """

    faults: dict[str, str] = field(default_factory=dict)
    params: dict[str, float] | None = None
    mission: tuple | None = ()
    temp_files: list[str] = field(default_factory=list)


def read_disk(folder: Path) -> DiskState:
    """Decode the parameter and mission blobs of ``folder`` (nothing is changed there)."""
    st = DiskState(temp_files=[p.name for p in stale_temp_files(folder)])
    blob = _read(folder / PARAMS_STORAGE_NAME)
    if blob is not None:
        got = decode_params_blob(blob)
        if isinstance(got, str):
            st.faults[PARAMS_STORAGE_NAME] = got
        else:
            st.params = {}
            for line in got[0].splitlines():
                name, _, value = line.partition(",")
                with contextlib.suppress(ValueError):
                    st.params[name] = float(value)
    blob = _read(folder / MISSION_STORAGE_NAME)
    if blob is not None:
        items, why = decode_mission(blob)
        if why is not None:
            st.faults[MISSION_STORAGE_NAME] = why
            st.mission = None
        else:
            st.mission = mission_key(items)
    return st


def _read(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        return None


# ---------------------------------------------------------------------- the SITL process and its link
def _free_tcp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


def _pump(stream, out: queue.Queue) -> None:
    for line in stream:
        out.put(line)
    out.put(None)


class SitlProcess:
    """``quadarm sitl --vehicle bare --speedup 0`` on ``storage`` with the storage hook's delay, and a
    pymavlink TCP connection to it."""

    def __init__(self, storage: Path, log: Path, step_delay_s: float) -> None:
        self.port = _free_tcp_port()
        self.udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)  # the UDP-out listener (never read)
        self.udp.bind((LOOPBACK, 0))
        cmd = [sys.executable, "-m", "gcs_tools.cli", "sitl", "--speedup", "0", "--vehicle", "bare",
               "--tcp", f"{LOOPBACK}:{self.port}", "--udp-out", "{}:{}".format(*self.udp.getsockname()),
               "--storage", str(storage)]
        env = {**os.environ, "PYTHONPATH": str(ROOT), "MAVLINK20": "1", STORAGE_DELAY_ENV: repr(step_delay_s)}
        self._log = log.open("ab")
        self.proc = subprocess.Popen(cmd, cwd=storage.parent, stdout=subprocess.PIPE, stderr=self._log, env=env)
        self.conn: Any = None
        lines: queue.Queue = queue.Queue()
        threading.Thread(target=_pump, args=(self.proc.stdout, lines), daemon=True).start()
        deadline = time.monotonic() + START_WALL_S
        while True:
            line = lines.get(timeout=max(0.1, deadline - time.monotonic()))
            if line is None:
                raise RuntimeError(f"quadarm sitl ended before its start line (log {log})")
            if line.startswith(b"quadarm sitl: MAVLink on"):
                break
        self.conn = mavutil.mavlink_connection(f"tcp:{LOOPBACK}:{self.port}", source_system=255,
                                               source_component=190)

    def kill(self) -> None:
        """SIGKILL (no clean-up of any kind in the vehicle) and wait for it."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(timeout=10)

    def close(self) -> None:
        self.kill()
        if self.conn is not None:
            with contextlib.suppress(OSError):
                self.conn.close()
        if self.proc.stdout is not None:
            self.proc.stdout.close()
        self._log.close()
        self.udp.close()

    def recv(self, types: tuple[str, ...], until: float, pred: Callable[[Any], bool] = lambda m: True):
        """The next message of one of ``types`` passing ``pred``, or None at wall time ``until``."""
        while time.monotonic() < until and self.proc.poll() is None:
            with contextlib.redirect_stdout(io.StringIO()):  # pymavlink prints "EOF on TCP socket" once killed
                m = self.conn.recv_match(type=list(types), blocking=True, timeout=0.1)
            if m is not None and pred(m):
                return m
        return None

    def read_params(self, names: list[str]) -> dict[str, float]:
        """PARAM_REQUEST_READ of each name (asked again until answered); the values read."""
        got: dict[str, float] = {}
        until = time.monotonic() + IO_WALL_S
        while len(got) < len(names) and time.monotonic() < until:
            for name in names:
                if name not in got:
                    self.conn.mav.param_request_read_send(1, 1, name.encode(), -1)
            ask_until = min(until, time.monotonic() + 0.5)
            while len(got) < len(names):
                m = self.recv(("PARAM_VALUE",), ask_until)
                if m is None:
                    break
                if m.param_id in names:
                    got[m.param_id] = float(m.param_value)
        return got

    def set_params_burst(self, values: dict[str, float]) -> None:
        """Every PARAM_SET in one TCP write (the vehicle takes them in one tick, and one save)."""
        mav = self.conn.mav
        frames = b"".join(mav.param_set_encode(1, 1, name.encode(), value, MAV.MAV_PARAM_TYPE_REAL32).pack(mav)
                          for name, value in values.items())
        self.conn.write(frames)

    def upload(self, items: list[MissionItem]) -> int | None:
        """Upload ``items`` (MISSION_COUNT, items as requested); the MISSION_ACK type, None if none came."""
        until = time.monotonic() + IO_WALL_S
        self.conn.mav.mission_count_send(1, 1, len(items), MAV.MAV_MISSION_TYPE_MISSION)
        while True:
            m = self.recv(("MISSION_REQUEST_INT", "MISSION_REQUEST", "MISSION_ACK"), until)
            if m is None:
                return None
            if m.get_type() == "MISSION_ACK":
                return m.type
            if 0 <= m.seq < len(items):
                it = items[m.seq]
                self.conn.mav.mission_item_int_send(1, 1, it.seq, it.frame, it.command, 0, it.autocontinue,
                                                    it.param1, it.param2, it.param3, it.param4, int(it.x),
                                                    int(it.y), it.z, MAV.MAV_MISSION_TYPE_MISSION)

    def download(self) -> tuple | None:
        """The mission's :func:`mission_key` after item 0 (home is the vehicle's, not the stored item)."""
        until = time.monotonic() + IO_WALL_S
        self.conn.mav.mission_request_list_send(1, 1, MAV.MAV_MISSION_TYPE_MISSION)
        m = self.recv(("MISSION_COUNT",), until)
        if m is None:
            return None
        out = []
        for seq in range(1, m.count):
            self.conn.mav.mission_request_int_send(1, 1, seq, MAV.MAV_MISSION_TYPE_MISSION)
            it = self.recv(("MISSION_ITEM_INT",), until, lambda x, s=seq: x.seq == s)
            if it is None:
                return None
            out.append(item_key(MissionItem(it.seq, it.frame, it.command, it.param1, it.param2, it.param3,
                                            it.param4, it.x, it.y, it.z, it.autocontinue)))
        self.conn.mav.mission_ack_send(1, 1, MAV.MAV_MISSION_ACCEPTED, MAV.MAV_MISSION_TYPE_MISSION)
        return tuple(out)

    def arm_probe(self) -> str:
        """Ask to arm until the answer is not "no valid state estimate" (the estimator aligns in a second
        or two of simulated time, and before that the vehicle gives no other reason): "" when it armed
        (it is disarmed again at once), else the reason it refused."""
        until = time.monotonic() + IO_WALL_S
        why = "no answer"
        while time.monotonic() < until:
            why = self._arm_once()
            if "no valid state estimate" not in why:
                return why
            time.sleep(0.05)
        return why

    def _arm_once(self) -> str:
        until = time.monotonic() + IO_WALL_S
        self.conn.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
        texts = []
        while time.monotonic() < until:
            m = self.recv(("COMMAND_ACK", "STATUSTEXT"), until)
            if m is None:
                break
            if m.get_type() == "STATUSTEXT":
                texts.append(m.text)
            elif m.command == MAV.MAV_CMD_COMPONENT_ARM_DISARM and m.result != MAV.MAV_RESULT_IN_PROGRESS:
                if m.result == MAV.MAV_RESULT_ACCEPTED:
                    self.conn.mav.command_long_send(1, 1, MAV.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0, 21196,
                                                    0, 0, 0, 0, 0)
                    return ""
                # the reason follows the ack or came just before it
                reason = self.recv(("STATUSTEXT",), time.monotonic() + 0.3, lambda t: "PreArm" in t.text)
                texts += [reason.text] if reason is not None else []
                return next((t for t in texts if "PreArm" in t), "refused")
        return "no answer"


# ---------------------------------------------------------------------- the process-level kill test
def _write_marks(folder: Path, name: str) -> tuple:
    """What changes on disk when blob ``name`` starts to be written, however the storage writes it: a new
    temporary file beside it, or the file itself (inode, size, modification time)."""
    try:
        st = os.stat(folder / name)
        own = (st.st_ino, st.st_size, st.st_mtime_ns)
    except FileNotFoundError:
        own = None
    return own, tuple(p.name for p in stale_temp_files(folder) if p.name.startswith(f".{name}."))


def _classify(old: float | tuple | None, new: float | tuple, value: float | tuple | None) -> str:
    if value == new:
        return "new"
    if value == old:
        return "old"
    return "mixed"


def kill_test(runs: int, seed: int, workdir: Path, step_delay_s: float = STEP_DELAY_S) -> dict:
    """``runs`` SIGKILLs of ``quadarm sitl`` during parameter and mission writes (see the module).

    workdir: a folder for the storage and the processes' logs. step_delay_s: the storage hook's pause at
    each write step (s). Returns ``runs``, ``corrupted``, ``mixed``, ``old``, ``new``, ``between``,
    ``mid_write`` (kills that found a write's temporary file on disk), ``boot_mismatch`` (a boot that did
    not load what was on disk, or reported a storage fault), ``wall_s``, and one record per run.
    """
    t_start = time.monotonic()
    workdir = Path(workdir)
    storage = workdir / "storage"
    storage.mkdir(parents=True, exist_ok=True)
    log = workdir / "sitl.log"
    rng = random.Random(seed)
    names = [name for name, _, _ in TRACKED_PARAMS]
    counts = {"runs": 0, "corrupted": 0, "mixed": 0, "old": 0, "new": 0, "between": 0, "mid_write": 0,
              "boot_mismatch": 0}
    records: list[dict] = []
    expected: DiskState | None = None  # what the last kill left on disk (None: the first boot)

    def boot_check(sitl: SitlProcess) -> tuple[dict[str, float], tuple, list[str], str]:
        params = sitl.read_params(names)
        mission = sitl.download()
        problems = []
        if expected is not None:
            want_params = {n: expected.params[n] for n in names} if expected.params else None
            if want_params is not None and params != want_params:
                problems.append(f"params read back {params}, on disk {want_params}")
            if mission != (expected.mission or ())[1:]:
                problems.append("mission read back differs from the one on disk")
        why = sitl.arm_probe()
        if why.startswith("PreArm: stored "):  # fcu/storage.py's refusals
            problems.append(f"storage fault at boot: {why}")
        return params, mission or (), problems, why

    sitl = SitlProcess(storage, log, step_delay_s)
    try:
        for run in range(runs + 1):
            old_params, old_mission, problems, probe = boot_check(sitl)
            if records:
                records[-1]["boot_problems"] = problems
                records[-1]["arm_probe"] = probe
                counts["boot_mismatch"] += bool(problems)
            if run == runs:
                break
            gen = run + 1
            new_params = param_values(gen)
            new_items = mission_items(gen)
            mode = rng.choice(("params_write", "mission_write", "params_write", "mission_write", "uniform"))
            delay_s = rng.uniform(0.0, KILL_WINDOW_S) if mode == "uniform" else rng.uniform(0.0, 5 * step_delay_s)
            target = {"params_write": PARAMS_STORAGE_NAME, "mission_write": MISSION_STORAGE_NAME}.get(mode)
            killed = threading.Event()
            kill_info: dict[str, Any] = {}

            def killer(target=target, delay_s=delay_s, killed=killed, kill_info=kill_info, proc=sitl) -> None:
                t0 = time.monotonic()
                if target is not None:  # wait for that blob's write to start, then a bit
                    before = _write_marks(storage, target)
                    while time.monotonic() - t0 < KILL_WINDOW_S + 1.0 and _write_marks(storage, target) == before:
                        time.sleep(0.0005)
                    kill_info["write_seen_s"] = round(time.monotonic() - t0, 4)
                time.sleep(delay_s)
                kill_info["temp_at_kill"] = [p.name for p in stale_temp_files(storage)]
                proc.kill()
                killed.set()

            thread = threading.Thread(target=killer, daemon=True)
            sitl.set_params_burst(new_params)
            thread.start()
            ack = None
            with contextlib.suppress(OSError, ConnectionError, struct.error, ValueError):
                ack = sitl.upload(new_items)
            killed.wait(timeout=KILL_WINDOW_S + 5.0)
            thread.join(timeout=5.0)
            sitl.close()

            disk = read_disk(storage)
            new_mkey = mission_key(new_items)[1:]  # after home: the vehicle answers item 0 with its own home
            rec: dict[str, Any] = {"gen": gen, "mode": mode, "delay_s": round(delay_s, 4), **kill_info,
                                   "upload_ack": ack, "faults": dict(disk.faults)}
            outcomes = []
            if disk.faults:
                counts["corrupted"] += 1
                outcome = "corrupted"
            else:
                had_params = expected is not None and expected.params is not None
                for name in names:
                    if disk.params is not None:
                        value = disk.params.get(name)
                    else:  # no blob yet: the vehicle boots on its defaults, as it did (a blob lost is "mixed")
                        value = None if had_params else old_params.get(name)
                    outcomes.append(_classify(old_params.get(name), new_params[name], value))
                stored = disk.mission or ()
                outcomes.append(_classify(tuple(old_mission), new_mkey, stored[1:]))
                if "mixed" in outcomes:
                    counts["mixed"] += 1
                    outcome = "mixed"
                elif all(o == "new" for o in outcomes):
                    outcome = "new"
                elif all(o == "old" for o in outcomes):
                    outcome = "old"
                else:
                    outcome = "between"
                counts[outcome] += 1
            rec["outcome"] = outcome
            rec["items"] = outcomes
            counts["mid_write"] += bool(kill_info.get("temp_at_kill"))
            counts["runs"] += 1
            records.append(rec)
            expected = disk
            sitl = SitlProcess(storage, log, step_delay_s)
    finally:
        sitl.close()
    return {**counts, "wall_s": round(time.monotonic() - t_start, 1), "records": records}


# ---------------------------------------------------------------------- the in-process crash-point test
class DiskHal(NullHal):
    """A board with nothing connected whose storage is a :class:`~sitl.hal_sim.FileStorage` folder."""

    def __init__(self, folder: Path, n_links: int = 1) -> None:
        super().__init__(n_links)
        self.files = FileStorage(folder)

    def storage_read(self, name: str) -> bytes | None:
        return self.files.storage_read(name)

    def storage_write(self, name: str, data: bytes) -> None:
        self.files.storage_write(name, data)


def _boot(folder: Path):
    from fcu.copter import Copter

    return Copter(DiskHal(folder))


def _write_generation(copter, gen: int, only: str | None = None) -> None:
    """Store generation ``gen`` of every blob (or of ``only``) through the vehicle's own writers."""
    if only in (None, PARAMS_STORAGE_NAME):
        for name, value in param_values(gen).items():
            copter.params.set(name, value)
        copter.params.save(copter.hal)
    if only in (None, MISSION_STORAGE_NAME):
        copter.mission.replace(mission_items(gen))
    if only in (None, FENCE_STORAGE_NAME):
        copter.polyfence.store.replace(fence_items(gen))
    if only in (None, SIGNING_STORAGE_NAME):
        copter.gcs.signing.state.set_key(signing_key(gen), 1_000_000 * gen)
        copter.gcs.signing.save()


def _generation_of(copter) -> dict[str, int | None]:
    """Which generation (1 or 2) each blob holds as the vehicle loaded it; None for neither."""
    out: dict[str, int | None] = {}
    vals = {name: copter.params.get(name) for name, _, _ in TRACKED_PARAMS}
    out[PARAMS_STORAGE_NAME] = next((g for g in (1, 2) if vals == param_values(g)), None)
    m = mission_key(copter.mission.items)
    out[MISSION_STORAGE_NAME] = next((g for g in (1, 2) if m == mission_key(mission_items(g))), None)
    f = mission_key(copter.polyfence.store.items)
    out[FENCE_STORAGE_NAME] = next((g for g in (1, 2) if f == mission_key(fence_items(g))), None)
    key = copter.gcs.signing.state.key_to_store()
    out[SIGNING_STORAGE_NAME] = next((g for g in (1, 2) if key == signing_key(g)), None)
    return out


def crash_point_test(workdir: Path | None = None) -> dict:
    """Cut a write of each blob at every step of ``atomic_write_bytes`` and boot on what is left.

    Generation 1 of every blob is stored, then generation 2 of one blob is written with a hook that
    copies the folder (temporary file included) at each step: a process killed there leaves exactly that.
    Each copy is booted: the leftover temporary file must be removed, no blob refused, each blob wholly
    generation 1 (cut before the rename) or 2 (after it). Returns ``runs`` (copies booted), ``corrupted``,
    ``mixed``, ``old``, ``new``, ``stale_removed`` and ``points`` (blob, step → generation found).
    """
    own = workdir is None
    root = Path(tempfile.mkdtemp(prefix="crashpoints-")) if own else Path(workdir)
    counts = {"runs": 0, "corrupted": 0, "mixed": 0, "old": 0, "new": 0, "stale_removed": 0, "wrong_step": 0}
    points: dict[str, dict[str, int | None]] = {}
    try:
        for blob in BLOBS:
            base = root / blob.replace(".", "_")
            live = base / "live"
            copter = _boot(live)
            _write_generation(copter, 1)
            snaps: list[tuple[str, Path]] = []

            def snapshot(step: str, live=live, base=base, snaps=snaps) -> None:
                dest = base / f"at_{len(snaps)}_{step}"
                shutil.copytree(live, dest)
                snaps.append((step, dest))

            copter.hal.files.on_step = snapshot
            _write_generation(copter, 2, only=blob)
            copter.hal.files.on_step = None
            points[blob] = {}
            for step, folder in snaps:
                after = _boot(folder)
                counts["runs"] += 1
                counts["stale_removed"] += after.hal.files.stale_removed
                faults = [f.blob for f in after.storage_faults()] + ([SIGNING_STORAGE_NAME]
                                                                     if after.gcs.signing.store_fault else [])
                gens = _generation_of(after)
                points[blob][step] = gens[blob]
                if faults:
                    counts["corrupted"] += 1
                elif None in gens.values() or any(g != 1 for b, g in gens.items() if b != blob):
                    counts["mixed"] += 1
                else:
                    counts["old" if gens[blob] == 1 else "new"] += 1
                    cut_before_rename = WRITE_STEPS.index(step) < WRITE_STEPS.index("replaced")
                    counts["wrong_step"] += gens[blob] != (1 if cut_before_rename else 2)
    finally:
        if own:
            shutil.rmtree(root, ignore_errors=True)
    return {**counts, "points": points}


# ---------------------------------------------------------------------- torn and cut blobs
def torn_blob_test() -> dict:
    """What a storage that is *not* atomic could leave (a board writing flash in place): for each blob,
    the new one cut at every length, and the new one's first k bytes over the old one's rest, for every k.
    Each must be refused by its decoder or decode to exactly the old or the new content. Returns ``runs``
    (blobs decoded), ``refused``, ``mixed`` (decoded to something else: must be 0), ``old``, ``new``."""
    from fcu.copter import Copter
    from fcu.mavlink.signing import encode_store
    from fcu.mission.store import encode_mission
    from fcu.params import encode_params_blob

    registry = Copter(NullHal(), load_params=False).params  # every parameter of the vehicle: a blob of 10 kB

    def params_blob(gen: int) -> bytes:
        for name, value in param_values(gen).items():
            registry.set(name, value)
        return encode_params_blob(registry.dumps())

    def params_decode(b: bytes):
        got = decode_params_blob(b)
        return None if isinstance(got, str) else got[0]

    def mission_decode(b: bytes):
        items, why = decode_mission(b)
        return None if why is not None else mission_key(items)

    def fence_decode(b: bytes):
        items, why = decode_mission(b, check=check_fence)
        return None if why is not None else mission_key(items)

    def signing_decode(b: bytes):
        got = decode_store(b)
        return None if isinstance(got, str) else got

    cases = [(params_blob(1), params_blob(2), params_decode),
             (encode_mission(mission_items(1)), encode_mission(mission_items(2)), mission_decode),
             (encode_mission(fence_items(1)), encode_mission(fence_items(2)), fence_decode),
             (encode_store(signing_key(1), 1000), encode_store(signing_key(2), 2000), signing_decode)]
    counts = {"runs": 0, "refused": 0, "mixed": 0, "old": 0, "new": 0}
    for old, new, decode in cases:
        want_old, want_new = decode(old), decode(new)
        assert want_old is not None and want_new is not None
        variants = [new[:k] for k in range(len(new))] + [new[:k] + old[k:] for k in range(len(new) + 1)]
        for blob in variants:
            got = decode(blob)
            counts["runs"] += 1
            if got is None:
                counts["refused"] += 1
            elif got == want_new:
                counts["new"] += 1
            elif got == want_old:
                counts["old"] += 1
            else:
                counts["mixed"] += 1
    return counts


def main(argv: list[str] | None = None) -> int:
    """``python -m sitl.killtest``: run the tests, print one JSON line; exit 1 if anything was corrupt or mixed."""
    ap = argparse.ArgumentParser(prog="python -m sitl.killtest", description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=20, help="process kills (default 20)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--workdir", type=Path, default=None, help="keep the storage and logs here")
    ap.add_argument("--json", action="store_true", help="only the JSON line")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="killtest-") as tmp:
        workdir = args.workdir or Path(tmp)
        kills = kill_test(args.runs, args.seed, workdir)
        crash = crash_point_test(workdir / "crash_points")
    torn = torn_blob_test()
    records = kills.pop("records")
    out = {"kill_test": kills, "crash_points": {k: v for k, v in crash.items() if k != "points"}, "torn": torn}
    if not args.json:
        for rec in records:
            print(json.dumps(rec))
    print(json.dumps(out))
    bad = kills["corrupted"] + kills["mixed"] + kills["boot_mismatch"] + crash["corrupted"] + crash["mixed"] \
        + crash["wrong_step"] + torn["mixed"]
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
