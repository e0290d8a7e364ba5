"""The MAVLink signing key: read from its file, checked, never copied anywhere else.

A key file holds the 32-byte secret raw (32 bytes) or as 64 hex digits (a trailing newline allowed),
and must be a regular file that neither the group nor others may use (mode 0600 or 0400, as ssh
asks of a private key; checked on the open descriptor, before a byte is read).  The scenario names the file, never the key; a run folder,
a log, ``endpoints.json`` or a tlog never holds it.  ``swarm-emu keygen FILE`` writes a new one.
"""

from __future__ import annotations

import os
import secrets
from pathlib import Path

from swarm_emu.files import FileRefused, read_bounded

__all__ = ["KEY_BYTES", "read_key", "write_key"]

KEY_BYTES = 32  # MAVLink 2's secret key


def read_key(path: str | Path) -> bytes:
    """The 32-byte secret in ``path``; ValueError saying what is wrong (never showing the key)."""
    p = Path(path)
    try:
        data = read_bounded(p, 4096, "signing key file", private=True)
    except FileRefused as e:
        raise ValueError(str(e)) from None
    if len(data) == KEY_BYTES:
        return data
    text = data.strip()
    if len(text) == 2 * KEY_BYTES:
        try:
            return bytes.fromhex(text.decode("ascii"))
        except (UnicodeDecodeError, ValueError):
            pass
    raise ValueError(
        f"{p}: a signing key file holds 32 raw bytes or 64 hex digits, not {len(data)} bytes of "
        "something else; `swarm-emu keygen FILE` writes one"
    )


def write_key(path: str | Path) -> Path:
    """A new random key as 64 hex digits in ``path`` (created 0600; an existing file is not replaced)."""
    p = Path(path)
    fd = os.open(p, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(secrets.token_hex(KEY_BYTES) + "\n")
    return p
