"""Reading a file that a user (or anyone who can write to a path the user names) hands a command.

Every file a command reads goes through ``read_bounded``: a scenario, a signing key, a link model,
``endpoints.json``, credentials, tlogs, ``stack_frames.npz``, a vehicle's ``rx.bin``.  It opens the
path without following a FIFO's wait (O_NONBLOCK), checks the *open descriptor* (``fstat``, so a
path swapped between a check and the read changes nothing): a regular file, not a device, a FIFO or
a socket, at most ``limit`` bytes (``st_size`` is 0 for /dev/zero: it is never trusted alone), and
reads at most limit + 1 bytes, so a file that grows while it is read is refused too.  ``private``
adds the rule of ssh for secrets: no permission bit for the group or others.

Errors are ``FileRefused`` (a ValueError) with one line that names the file and says what is wrong.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

__all__ = ["FileRefused", "read_bounded", "read_text_bounded", "MIB"]

MIB = 1024 * 1024


class FileRefused(ValueError):
    """A file that cannot be read as asked: the message names it and says why, in one line."""


def read_bounded(path: str | Path, limit: int, what: str = "file", private: bool = False) -> bytes:
    """The bytes of regular file ``path``, at most ``limit`` of them; ``private``: refused if the group or
    others have any permission on it.  FileRefused says why not."""
    p = str(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | getattr(os, "O_CLOEXEC", 0) | getattr(os, "O_NOCTTY", 0))
    except FileNotFoundError:
        raise FileRefused(f"{p}: no such file") from None
    except IsADirectoryError:
        raise FileRefused(f"{p}: is a directory, not a {what}") from None
    except OSError as e:
        raise FileRefused(f"{p}: cannot read the {what} ({e.strerror})") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise FileRefused(f"{p}: is a directory, not a {what}")
        if not stat.S_ISREG(st.st_mode):
            kind = (
                "a FIFO"
                if stat.S_ISFIFO(st.st_mode)
                else "a device"
                if stat.S_ISCHR(st.st_mode) or stat.S_ISBLK(st.st_mode)
                else "a socket"
                if stat.S_ISSOCK(st.st_mode)
                else "not a file"
            )
            raise FileRefused(f"{p}: is {kind}, not a regular file; a {what} must be one")
        if private and st.st_mode & 0o077:
            raise FileRefused(
                f"{p}: the {what} has mode {stat.S_IMODE(st.st_mode):04o}: the group or others may "
                f"use it; chmod 600 {p}"
            )
        if st.st_size > limit:
            raise FileRefused(f"{p}: is {st.st_size:,} bytes; a {what} may be at most {limit:,}")
        os.set_blocking(fd, True)
        chunks, got = [], 0
        while got <= limit:
            chunk = os.read(fd, min(limit + 1 - got, MIB))
            if not chunk:
                break
            chunks.append(chunk)
            got += len(chunk)
        if got > limit:
            raise FileRefused(
                f"{p}: is more than {limit:,} bytes (it grew while read); a {what} may be at most {limit:,}"
            )
        return b"".join(chunks)
    except OSError as e:
        raise FileRefused(f"{p}: cannot read the {what} ({e.strerror})") from None
    finally:
        os.close(fd)


def read_text_bounded(path: str | Path, limit: int, what: str = "file", private: bool = False) -> str:
    """``read_bounded`` as UTF-8 text; FileRefused if it is not."""
    data = read_bounded(path, limit, what, private)
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise FileRefused(f"{path}: the {what} is not UTF-8 text (byte {e.start})") from None


def read_npz(path: str | Path, limit: int, keys: tuple[str, ...], what: str = "array file") -> dict:
    """The arrays ``keys`` of the .npz at ``path`` (numpy's savez / savez_compressed), each 1-D and of one
    length, no pickles.  Before anything is allocated, each member's header (shape and dtype) is held to the
    size that the zip says it unpacks to, and that to ``limit``: a header claiming 10^10 floats, a zip bomb,
    garbage or a missing key is FileRefused, never a MemoryError or a traceback."""
    import io
    import zipfile

    import numpy as np
    from numpy.lib import format as npformat

    data = read_bounded(path, limit, what)
    try:
        zf = zipfile.ZipFile(io.BytesIO(data))
        infos = {i.filename.removesuffix(".npy"): i for i in zf.infolist()}
    except (zipfile.BadZipFile, ValueError, OSError) as e:
        raise FileRefused(f"{path}: not a numpy .npz {what} ({e})") from None
    missing = [k for k in keys if k not in infos]
    if missing:
        raise FileRefused(
            f"{path}: the {what} has no {', '.join(missing)} (it has {', '.join(sorted(infos)) or 'nothing'})"
        )
    out, total, length = {}, 0, None
    for k in keys:
        info = infos[k]
        total += info.file_size
        if total > limit:
            raise FileRefused(f"{path}: the {what} unpacks to more than {limit:,} bytes")
        try:
            with zf.open(info) as f:
                version = npformat.read_magic(f)
                read_header = npformat.read_array_header_1_0 if version == (1, 0) else npformat.read_array_header_2_0
                shape, _, dtype = read_header(f, max_header_size=10_000)
                if dtype.hasobject:
                    raise ValueError("it holds Python objects")
                if len(shape) != 1:
                    raise ValueError(f"shape {shape}, not one column")
                if shape[0] * dtype.itemsize > info.file_size:
                    raise ValueError(
                        f"its header claims {shape[0]:,} values of {dtype}, more than its {info.file_size:,} bytes hold"
                    )
                arr = np.frombuffer(f.read(shape[0] * dtype.itemsize), dtype=dtype)
                if arr.shape != shape:
                    raise ValueError("it is cut short")
        except (ValueError, OSError, EOFError, zipfile.BadZipFile, KeyError) as e:
            raise FileRefused(f"{path}: {k} in the {what} cannot be read: {e}") from None
        if not arr.dtype.isnative:
            arr = arr.astype(arr.dtype.newbyteorder("="))
        if length is not None and len(arr) != length:
            raise FileRefused(f"{path}: {k} in the {what} has {len(arr)} values, the others {length}")
        length = len(arr)
        out[k] = arr
    return out
