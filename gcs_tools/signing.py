"""MAVLink2 signing on the ground side: key files, and a pymavlink connection that signs and checks.

A key file (``--signing-key FILE``) holds either

- exactly 32 bytes: the raw secret key, used as it is; or
- a passphrase: one line of printable ASCII without spaces (a final newline is dropped), of
  any length but 32 bytes. The key is SHA-256 of the passphrase's ASCII bytes, as MAVProxy's
  ``signing`` module derives it (``signing setup PASSPHRASE`` / ``signing key PASSPHRASE``),
  so the same passphrase works in both. A 32-character passphrase needs its newline
  (``echo`` writes one), or it is read as a raw key.

Anything else (missing, empty, binary of another size, several lines) is refused with a
:class:`KeyFileError` saying what the file must hold (``quadarm`` exit code 2).

With a key, the connection signs every frame it sends (pymavlink's ``setup_signing``, the
timestamp from the wall clock in 10 µs units since 1 January 2015, as MAVProxy) and refuses
every incoming frame that is unsigned or fails the check, but RADIO_STATUS and RADIO (what a
telemetry radio injects, as MAVProxy allows them).
"""

from __future__ import annotations

import hashlib
import os
import time
from pathlib import Path
from typing import Any

from pymavlink.dialects.v20 import ardupilotmega as mavlink

from gcs_tools.vehicle import UsageError

KEY_BYTES = 32
SIGNING_EPOCH_UNIX_S = 1_420_070_400  # 1 January 2015 00:00 UTC: MAVLink's signing timestamps count from it
MAX_KEY_FILE_BYTES = 4096  # a passphrase file is one short line; anything bigger is not a key file
UNSIGNED_FROM_RADIO = frozenset({mavlink.MAVLINK_MSG_ID_RADIO_STATUS, mavlink.MAVLINK_MSG_ID_RADIO})


class KeyFileError(UsageError):
    """The key file cannot be used: missing, unreadable, or neither 32 raw bytes nor a one-line passphrase."""


def passphrase_to_key(passphrase: str) -> bytes:
    """The 32-byte key of a passphrase: SHA-256 of its ASCII bytes (MAVProxy's ``passphrase_to_key``)."""
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def read_key_file(path: str | os.PathLike[str]) -> bytes:
    """The 32-byte secret key a key file holds (see the module docstring); raises :class:`KeyFileError`."""
    p = Path(path)
    what = ("a key file holds 32 raw bytes, or one line of passphrase (printable ASCII, no spaces), "
            "as MAVProxy's `signing setup PASSPHRASE` takes it")
    try:
        with p.open("rb") as f:
            data = f.read(MAX_KEY_FILE_BYTES + 1)
    except FileNotFoundError:
        raise KeyFileError(f"signing key file {p} does not exist; {what}") from None
    except OSError as err:
        raise KeyFileError(f"cannot read signing key file {p}: {err.strerror or err}") from None
    if len(data) == KEY_BYTES:
        return data
    if not data:
        raise KeyFileError(f"signing key file {p} is empty; {what}")
    if len(data) > MAX_KEY_FILE_BYTES:
        raise KeyFileError(f"signing key file {p} is larger than {MAX_KEY_FILE_BYTES} bytes; {what}")
    text = data.removesuffix(b"\n").removesuffix(b"\r")
    if not text or not all(0x21 <= b <= 0x7E for b in text):
        raise KeyFileError(f"signing key file {p} is {len(data)} bytes and not a one-line passphrase; {what}")
    return passphrase_to_key(text.decode("ascii"))


def signing_timestamp_now() -> int:
    """The wall clock as a signing timestamp: 10 µs units since 1 January 2015 (as MAVProxy's)."""
    return int((max(time.time(), SIGNING_EPOCH_UNIX_S) - SIGNING_EPOCH_UNIX_S) * 100_000)


def _allow_unsigned(mav: Any, msg_id: int) -> bool:
    return msg_id in UNSIGNED_FROM_RADIO


def enable_signing(conn: Any, key: bytes) -> None:
    """Sign what ``conn`` (a pymavlink mavfile) sends with ``key`` and refuse unsigned or badly signed frames."""
    if len(key) != KEY_BYTES:
        raise ValueError(f"a signing key is {KEY_BYTES} bytes")
    conn.setup_signing(bytes(key), sign_outgoing=True, allow_unsigned_callback=_allow_unsigned,
                       initial_timestamp=max(signing_timestamp_now(), conn.mav.signing.timestamp))


def disable_signing(conn: Any) -> None:
    """Neither sign nor check any more (pymavlink then takes signed frames without checking them)."""
    conn.disable_signing()


def frame_is_signed(msg: Any) -> bool:
    """The frame carried a signature (whether or not this side could check it)."""
    header = getattr(msg, "_header", None)
    return bool(header is not None and header.incompat_flags & mavlink.MAVLINK_IFLAG_SIGNED)


__all__ = ["KEY_BYTES", "KeyFileError", "disable_signing", "enable_signing", "frame_is_signed", "passphrase_to_key",
           "read_key_file", "signing_timestamp_now"]
