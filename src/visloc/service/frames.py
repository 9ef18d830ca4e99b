"""The frames the front end and its workers speak over a worker's standard input and output:
a length prefix, then the payload (a JSON header, or the raw image bytes). Its own module, so
that the front end and a test worker read them without importing a map session."""

from __future__ import annotations

import struct
from typing import BinaryIO

#: Frames larger than this are refused (the front end limits uploads well below it).
MAX_FRAME = 256 * 1024 * 1024
#: The length prefix of every frame (both directions).
FRAME_LENGTH = struct.Struct("<Q")
#: What a worker sends the moment it has read a whole request, before it works on it: a pool
#: whose worker closes its pipe before this knows the request was never seen (and may send it
#: to another worker); after it, the worker died answering. Answers are JSON, never empty.
ACKNOWLEDGED = b""


def write_frame(stream: BinaryIO, payload: bytes) -> None:
    """One length-prefixed frame."""
    stream.write(FRAME_LENGTH.pack(len(payload)) + payload)
    stream.flush()


def read_frame(stream: BinaryIO) -> bytes | None:
    """The next frame, or None at the end of the stream."""
    head = stream.read(FRAME_LENGTH.size)
    if len(head) < FRAME_LENGTH.size:
        return None
    (length,) = FRAME_LENGTH.unpack(head)
    if length > MAX_FRAME:
        raise ValueError(f"frame of {length} bytes is larger than {MAX_FRAME}")
    payload = stream.read(length)
    if len(payload) < length:
        return None
    return payload
