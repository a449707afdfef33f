"""Reading numpy archives (``.npz``) that are not trusted: every member is checked before its data is read.

A zip states its member count and central directory size at its end, each member's name and uncompressed size in
that directory, and a ``.npy`` member its dtype and shape in its header. All of them are checked against the caller's
limits before a byte of array data is decompressed, so a deflate bomb, a header declaring 10¹² elements or a
directory of a million members is refused in kilobytes of memory; object arrays (pickles) are refused too. The file
itself is opened by :func:`onmodel.files.open_regular` (a regular file, its size bounded): :func:`load_npz` does
both, :func:`read_npz` reads an archive already open (a model bundle hashes the same descriptor first).
"""

from __future__ import annotations

import math
import os
import struct
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import IO

import numpy as np

from onmodel.errors import OnmodelError
from onmodel.files import Fail, open_regular

#: Room for a .npy member's magic and header besides its data.
NPY_HEADER_MAX = 4096
#: Central directory bytes allowed per member: a fixed 46-byte record, a short name, and zip64's extra field.
_DIRECTORY_BYTES_PER_MEMBER = 1024
_END_RECORD = b"PK\x05\x06"
_END_RECORD_BYTES = 22
_MAX_ZIP_COMMENT = 0xFFFF
#: Members past the expected ones that the end record may declare: a few strays get the precise error naming them
#: (from the directory), only an archive of thousands is refused from its end record alone.
_SPARE_MEMBERS = 64


def load_npz(path: Path, limits: Mapping[str, int], fail: Fail, *, max_file_bytes: int, owner: str,
             max_total_bytes: int | None = None) -> dict[str, np.ndarray]:
    """The arrays of the archive at ``path``, a regular file of at most ``max_file_bytes`` (see :func:`read_npz`)."""
    with os.fdopen(open_regular(path, fail, max_file_bytes), "rb") as fh:
        return read_npz(fh, limits, fail, owner=owner, max_total_bytes=max_total_bytes)


def read_npz(fh: IO[bytes], limits: Mapping[str, int], fail: Fail, *, owner: str,
             max_total_bytes: int | None = None) -> dict[str, np.ndarray]:
    """The arrays of the archive open in ``fh``, by name (without ``.npy``).

    Each member must be a ``.npy`` array named in ``limits`` holding at most ``limits[name]`` bytes of data, and all
    of them together at most ``max_total_bytes``; ``owner`` says who sets the limits, for the errors ``fail`` makes
    (an :class:`~onmodel.errors.OnmodelError`, whose message it prefixes with the file).
    """
    try:
        _check_directory_size(fh, len(limits) + _SPARE_MEMBERS, fail)
        with zipfile.ZipFile(fh) as zf:
            infos = zf.infolist()
            members = _members(infos, limits, fail, owner)
            if max_total_bytes is not None:
                declared = sum(info.file_size for info in infos)
                if declared > max_total_bytes + NPY_HEADER_MAX * len(infos):
                    raise fail(f"its arrays hold {declared} bytes, more than the {max_total_bytes} {owner} allows")
            arrays: dict[str, np.ndarray] = {}
            total = 0
            for key, info in members.items():
                with zf.open(info) as member:
                    arrays[key] = _read_npy(member, key, limits[key], fail, owner)
                total += arrays[key].nbytes
                if max_total_bytes is not None and total > max_total_bytes:
                    raise fail(f"its arrays hold more than the {max_total_bytes} bytes {owner} allows")
            return arrays
    except OnmodelError:  # what ``fail`` made
        raise
    except (OSError, ValueError, EOFError, zipfile.BadZipFile, struct.error) as err:
        raise fail(f"cannot read as a numpy archive without pickle: {err}") from err


def _check_directory_size(fh: IO[bytes], max_members: int, fail: Fail) -> None:
    """Refuse an archive whose end record declares more members, or a larger central directory, than ``max_members``
    could need: :class:`zipfile.ZipFile` would otherwise build an object for every entry before anything is checked.
    A file without an end record is left for ZipFile to call not a zip."""
    size = fh.seek(0, os.SEEK_END)
    span = min(size, _END_RECORD_BYTES + _MAX_ZIP_COMMENT)
    fh.seek(size - span)
    tail = fh.read(span)
    fh.seek(0)
    at = tail.rfind(_END_RECORD)
    if at < 0 or span - at < _END_RECORD_BYTES:
        return
    entries, directory_bytes = struct.unpack_from("<HI", tail, at + 10)
    if entries > max_members:
        raise fail(f"it has {entries} members, far more than the arrays it may hold")
    if directory_bytes > max_members * _DIRECTORY_BYTES_PER_MEMBER:
        raise fail(f"its zip directory is {directory_bytes} bytes, far more than its arrays need")


def _members(infos: list[zipfile.ZipInfo], limits: Mapping[str, int], fail: Fail,
             owner: str) -> dict[str, zipfile.ZipInfo]:
    """Name -> member, each a ``.npy`` that ``limits`` names, at most once, with a size its limit can hold."""
    members: dict[str, zipfile.ZipInfo] = {}
    for info in infos:
        if not info.filename.endswith(".npy"):
            raise fail(f"member {info.filename!r} is not a .npy array")
        key = info.filename[:-4]
        if key in members:
            raise fail(f"member {info.filename!r} is there twice")
        members[key] = info
    unexpected = sorted(set(members) - set(limits))
    if unexpected:
        raise fail(f"arrays {owner} does not describe: {', '.join(unexpected[:5])}")
    for key, info in members.items():
        if info.file_size > limits[key] + NPY_HEADER_MAX:
            raise fail(f"{key} is {info.file_size} bytes, more than {owner} allows for it ({limits[key]})")
    return members


def _read_npy(member: IO[bytes], key: str, limit: int, fail: Fail, owner: str) -> np.ndarray:
    """One ``.npy`` member: its header read and checked first (dtype, size), then exactly its data."""
    fmt = np.lib.format
    version = fmt.read_magic(member)
    shape, fortran, dtype = (fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0)(member)
    if dtype.hasobject:
        raise fail(f"{key} holds Python objects: cannot read as a numpy archive without pickle")
    nbytes = math.prod(shape) * dtype.itemsize
    if nbytes > limit:
        raise fail(f"{key} has shape {shape} ({nbytes} bytes of {dtype}), more than {owner} allows for it ({limit})")
    data = member.read(nbytes)
    if len(data) != nbytes:
        raise fail(f"{key} is truncated ({len(data)} of {nbytes} bytes)")
    return np.frombuffer(data, dtype).reshape(shape, order="F" if fortran else "C")
