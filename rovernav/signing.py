"""MAVLink 2 signing keys: one loader shared by the service and the SITL stub.

A key file holds one of (``format``):

- ``passphrase``: one line of ASCII text; the key is its SHA-256, exactly what MAVProxy's
  ``signing setup PASSPHRASE`` / ``signing key PASSPHRASE`` derive and send to ArduPilot;
- ``hex``: the 32-byte secret as 64 hex digits (ArduPilot's stored key, e.g. from a GCS export);
- ``raw``: exactly 32 bytes.

The format is stated, never guessed (a 64-hex-digit passphrase is legal MAVProxy input). A key
file that others can read is refused, as ssh refuses a private key that others can read.
"""

from __future__ import annotations

import hashlib
import os
import stat
from pathlib import Path

FORMATS = ("passphrase", "hex", "raw")
# MAVLink signing timestamps count 10 us units since 2015-01-01 00:00:00 UTC
EPOCH_2015 = 1420070400


class SigningKeyError(ValueError):
    pass


def passphrase_to_key(passphrase: str) -> bytes:
    return hashlib.sha256(passphrase.encode("ascii")).digest()


def load_key(path: str | os.PathLike, fmt: str = "passphrase") -> bytes:
    """The 32-byte secret in ``path``; :class:`SigningKeyError` (a ValueError) says what is wrong."""
    p = Path(path)
    if fmt not in FORMATS:
        raise SigningKeyError(f"format must be one of {', '.join(FORMATS)}, got {fmt!r}")
    try:
        st = p.stat()
        data = p.read_bytes()
    except OSError as e:
        raise SigningKeyError(f"cannot read {p}: {e.strerror}") from None
    if st.st_mode & stat.S_IROTH:
        raise SigningKeyError(f"{p} is readable by others (mode {stat.S_IMODE(st.st_mode):o}): chmod 600 it")
    if fmt == "raw":
        if len(data) != 32:
            raise SigningKeyError(f"{p}: a raw key is exactly 32 bytes, got {len(data)}")
        return data
    try:
        text = data.decode("ascii").strip()
    except UnicodeDecodeError:
        raise SigningKeyError(f"{p}: a {fmt} key file must be ASCII text") from None
    if fmt == "hex":
        try:
            key = bytes.fromhex(text)
        except ValueError:
            key = b""
        if len(key) != 32:
            raise SigningKeyError(f"{p}: a hex key is 64 hex digits (32 bytes)")
        return key
    if not text or any(c.isspace() for c in text):
        raise SigningKeyError(f"{p}: a passphrase is one word of printable ASCII (as MAVProxy's signing setup takes)")
    return passphrase_to_key(text)


def timestamp_now(unix_time: float) -> int:
    """The signing timestamp for a wall-clock time (10 us units since 2015)."""
    return int(max(unix_time - EPOCH_2015, 0.0) * 1e5)
