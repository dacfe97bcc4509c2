"""MAVLink 2 signing: the signing key file (32 raw bytes or 64 hex digits, readable by its owner
only) and the error a bad one raises. The link (``mavlink_bridge``) sets pymavlink's signing up
with the key.
"""
from __future__ import annotations

import stat
from pathlib import Path


class SigningKeyError(ValueError):
    """The signing key file is missing, unreadable, too open, or not 32 bytes."""


def load_signing_key(path: str | Path) -> bytes:
    """Read a 32-byte MAVLink 2 signing key from ``path``.

    The file holds the raw 32 bytes, or 64 hex digits (optionally with a trailing newline). It
    must be a regular file readable by its owner only (mode 0600 or 0400): a key that other users
    can read is no secret, so it is refused with a message saying how to fix it.
    """
    p = Path(path)
    try:
        st = p.stat()
    except OSError as exc:
        raise SigningKeyError(f"signing key file {p}: {exc.strerror}; create it with "
                              f"`head -c 32 /dev/urandom > {p} && chmod 600 {p}`") from exc
    if not stat.S_ISREG(st.st_mode):
        raise SigningKeyError(f"signing key file {p} is not a regular file")
    if st.st_mode & 0o077:
        raise SigningKeyError(
            f"signing key file {p} has mode {stat.S_IMODE(st.st_mode):04o}: group/other may read "
            f"it; run `chmod 600 {p}`")
    data = p.read_bytes()
    if len(data) == 32:
        return data
    text = data.strip()
    if len(text) == 64:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise SigningKeyError(
        f"signing key file {p} holds {len(data)} bytes: expected 32 raw bytes or 64 hex digits")
