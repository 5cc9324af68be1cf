"""The messages a caller hands to the MCAP writer (rigs/archive/mcap_writer.py): tables of
packed Message records, one message a row.

A `message_table` holds whole records; a payload that ends in a large array (a
SampleBlock's samples) is given as `MessageRows`, a small table of everything before the
array plus the array itself (or a `RowSource` that makes its rows on demand), so that the
writer copies the samples exactly once, into the chunk.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np

# the fields of a Message record before its payload (packed, no alignment)
_MESSAGE_HEADER = [("_op", "u1"), ("_len", "<u8"), ("_channel", "<u2"), ("_seq", "<u4"),
                   ("_log", "<u8"), ("_pub", "<u8")]


def message_table(payload: list[tuple], n: int) -> np.ndarray:
    """An empty table of n Message records whose payload has the (packed) fields `payload`.

    The caller fills "_log" (log time, ns) and the payload fields; `BlockWriter.write_tables`
    fills the rest of the record header.
    """
    return np.zeros(n, dtype=np.dtype(_MESSAGE_HEADER + list(payload)))


class RowSource(Protocol):
    """The tails of a `MessageRows` made on demand, straight into the chunk: `shape` is
    (rows, bytes per row); `fill(first, last, out)` writes rows first..last-1 into `out`
    (uint8, shape (last - first, bytes per row), rows not adjacent). The writer asks for
    each row exactly once, in order."""
    shape: tuple[int, int]

    def fill(self, first: int, last: int, out: np.ndarray) -> None: ...


@dataclass(frozen=True)
class MessageRows:
    """Messages whose payload ends in a fixed-size array: `head` (a `message_table` with
    everything before the array) and `tail` (n rows, C-contiguous: row i's bytes end
    message i, as its bytes lie in memory; or a `RowSource` that makes them). Nothing is
    copied until the messages are written into their chunk."""
    head: np.ndarray
    tail: np.ndarray | RowSource

    def __post_init__(self) -> None:
        contiguous = not isinstance(self.tail, np.ndarray) or self.tail.flags.c_contiguous
        if self.tail.shape[0] != self.head.size or not contiguous:
            raise ValueError("tail needs one C-contiguous row per message of head")

    @property
    def size(self) -> int:
        return self.head.size

    @property
    def itemsize(self) -> int:
        return self.head.dtype.itemsize + self.tail_bytes

    @property
    def tail_bytes(self) -> int:
        if not isinstance(self.tail, np.ndarray):
            return self.tail.shape[1]
        return math.prod(self.tail.shape[1:]) * self.tail.itemsize
