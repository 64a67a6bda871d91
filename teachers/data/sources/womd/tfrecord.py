"""TFRecord files read without TensorFlow, every checksum verified.

A TFRecord file is a sequence of records, each framed as::

    uint64 length        little-endian, bytes of data
    uint32 length_crc    masked CRC-32C of the 8 length bytes
    byte   data[length]
    uint32 data_crc      masked CRC-32C of data

``mask(crc) = ((crc >> 15) | (crc << 17)) + 0xa282ead8`` (mod 2**32). CRC-32C (Castagnoli) is
computed by ``google-crc32c`` (its C implementation; a pure-Python fallback it ships works too).
A short header, a short record, a wrong checksum or a length beyond the file end is a
:class:`~teachers.errors.RecordFormatError` naming the file, the record index and the byte
offset. Records are read one at a time, so a file is never held in memory whole.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from pathlib import Path
from typing import BinaryIO

import google_crc32c

from teachers.errors import RecordFormatError

__all__ = ["crc32c", "iter_records", "masked_crc32c", "record_bytes"]

_HEADER = struct.Struct("<QI")
_FOOTER = struct.Struct("<I")
_MASK_DELTA = 0xA282EAD8


def crc32c(data: bytes) -> int:
    """CRC-32C (Castagnoli) of ``data``: ``crc32c(b"123456789") == 0xE3069283``."""
    return int(google_crc32c.value(data))


def masked_crc32c(data: bytes) -> int:
    """The masked CRC-32C that TFRecord framing stores."""
    crc = crc32c(data)
    return (((crc >> 15) | (crc << 17)) + _MASK_DELTA) & 0xFFFFFFFF


def record_bytes(data: bytes) -> bytes:
    """``data`` framed as one TFRecord record (the inverse of :func:`iter_records`)."""
    length = struct.pack("<Q", len(data))
    return length + struct.pack("<I", masked_crc32c(length)) + data + \
        struct.pack("<I", masked_crc32c(data))


def _read_exact(stream: BinaryIO, size: int) -> bytes:
    chunks, left = [], size
    while left:
        chunk = stream.read(left)
        if not chunk:
            break
        chunks.append(chunk)
        left -= len(chunk)
    return b"".join(chunks)


def iter_records(path: Path) -> Iterator[bytes]:
    """Yield the data of every record of a TFRecord file, in file order.

    Args:
        path: The file (uncompressed TFRecord, as the Waymo Open Dataset ships it).

    Yields:
        The data bytes of each record, both checksums verified.

    Raises:
        RecordFormatError: A truncated header or record, a length beyond the end of the file,
            or a length or data checksum that does not match; names file, record and offset.
    """
    size = path.stat().st_size
    with path.open("rb") as stream:
        index, offset = 0, 0
        while True:
            header = _read_exact(stream, _HEADER.size)
            where = f"{path}: record {index} (byte offset {offset})"
            if not header:
                return
            if len(header) < _HEADER.size:
                raise RecordFormatError(f"{where}: truncated header, {len(header)} of "
                                        f"{_HEADER.size} bytes (length + its checksum)")
            length, length_crc = _HEADER.unpack(header)
            if masked_crc32c(header[:8]) != length_crc:
                raise RecordFormatError(f"{where}: length checksum {length_crc:#010x} does not "
                                        f"match the length bytes (expected "
                                        f"{masked_crc32c(header[:8]):#010x}): not a TFRecord "
                                        "file, or a corrupt one")
            end = offset + _HEADER.size + length + _FOOTER.size
            if end > size:
                raise RecordFormatError(f"{where}: truncated record, it needs {length} data "
                                        f"bytes + a 4-byte checksum, the file ends "
                                        f"{end - size} byte(s) short")
            data = _read_exact(stream, length)
            footer = _read_exact(stream, _FOOTER.size)
            if len(data) < length or len(footer) < _FOOTER.size:
                raise RecordFormatError(f"{where}: truncated record, the file ended while "
                                        "reading it")
            (data_crc,) = _FOOTER.unpack(footer)
            if masked_crc32c(data) != data_crc:
                raise RecordFormatError(f"{where}: data checksum {data_crc:#010x} does not "
                                        f"match the {length} data bytes (expected "
                                        f"{masked_crc32c(data):#010x}): corrupt record")
            yield data
            index += 1
            offset = end
