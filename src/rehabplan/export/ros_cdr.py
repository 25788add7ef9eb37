"""CDR encoding of many ROS 2 messages at once, vectorised over messages.

ROS 2 serialises messages as CDR (little-endian, a 4-byte encapsulation header ``00 01 00 00``,
each primitive aligned to its own size counted from the end of the header, strings as a
``uint32`` length including the terminating NUL, sequences as a ``uint32`` count then their
elements).  When every message of a topic has the same strings and sequence lengths (the same
frame names and joint names at every sample), every message has the same layout: only the
numbers differ.  :class:`CdrBatch` lays the fields out once and fills each numeric field for
all messages with one array assignment.  The bytes are those of ``mcap_ros2``'s per-message
encoder (tested), which takes about 100 µs a message against under 1 µs here: a 60 s program
at 1 kHz has 300 000 messages.
"""

from __future__ import annotations

import numpy as np

from rehabplan.export.mcap_file import Messages

HEADER = b"\x00\x01\x00\x00"
"""CDR encapsulation header: plain CDR, little-endian."""


class CdrBatch:
    """The CDR bytes of ``n`` messages of one type, built field by field in definition order.

    Parameters
    ----------
    n : int
        Number of messages.

    Notes
    -----
    Each numeric method takes a scalar (the same value in every message) or an (n,) array;
    :meth:`float64s` takes an (n, k) array.
    """

    def __init__(self, n: int) -> None:
        self.n = int(n)
        self._size = 0  # payload bytes so far (after the encapsulation header)
        self._fields: list[tuple[int, np.ndarray]] = []  # (offset, (n, k) uint8 or (k,) uint8)

    def _align(self, size: int) -> None:
        self._size += -self._size % size

    def _put(self, values: np.ndarray | float, dtype: str) -> None:
        arr = np.asarray(values, dtype=dtype)
        size = np.dtype(dtype).itemsize
        self._align(size)
        if arr.ndim == 0:
            raw = np.frombuffer(arr.tobytes(), dtype=np.uint8)
        else:
            arr = arr.reshape(self.n, -1)
            raw = np.ascontiguousarray(arr).view(np.uint8).reshape(self.n, -1)
        self._fields.append((self._size, raw))
        self._size += raw.shape[-1]

    def int32(self, values: np.ndarray | int) -> None:
        """An ``int32`` field."""
        self._put(values, "<i4")

    def uint32(self, values: np.ndarray | int) -> None:
        """A ``uint32`` field."""
        self._put(values, "<u4")

    def float64(self, values: np.ndarray | float) -> None:
        """A ``float64`` field."""
        self._put(values, "<f8")

    def float64s(self, values: np.ndarray) -> None:
        """A ``float64[]`` sequence of the same length in every message: (n, k) values."""
        arr = np.asarray(values, dtype=float).reshape(self.n, -1)
        self.uint32(arr.shape[1])
        if arr.shape[1]:
            self._put(arr, "<f8")

    def string(self, text: str) -> None:
        """A ``string`` field, the same in every message."""
        data = text.encode("utf-8")
        self.uint32(len(data) + 1)
        self._fields.append((self._size, np.frombuffer(data + b"\0", dtype=np.uint8)))
        self._size += len(data) + 1

    def strings(self, texts: list[str] | tuple[str, ...]) -> None:
        """A ``string[]`` sequence, the same in every message."""
        self.uint32(len(texts))
        for text in texts:
            self.string(text)

    def stamp(self, time_ns: np.ndarray) -> None:
        """A ``builtin_interfaces/Time`` from (n,) nanoseconds."""
        t = np.asarray(time_ns, dtype=np.int64)
        self.int32(t // 1_000_000_000)
        self.uint32(t % 1_000_000_000)

    def header(self, time_ns: np.ndarray, frame_id: str) -> None:
        """A ``std_msgs/Header``."""
        self.stamp(time_ns)
        self.string(frame_id)

    def vector3(self, values: np.ndarray) -> None:
        """A ``Vector3`` or ``Point`` from (n, 3) values."""
        v = np.asarray(values, dtype=float).reshape(self.n, 3)
        self._put(v, "<f8")

    def quaternion(self, values: np.ndarray) -> None:
        """A ``Quaternion`` from (n, 4) or (4,) values (x, y, z, w)."""
        q = np.asarray(values, dtype=float)
        self._put(np.broadcast_to(q, (self.n, 4)), "<f8")

    def messages(self) -> Messages:
        """The ``n`` encoded messages."""
        buf = np.zeros((self.n, len(HEADER) + self._size), dtype=np.uint8)
        buf[:, : len(HEADER)] = np.frombuffer(HEADER, dtype=np.uint8)
        for offset, raw in self._fields:
            start = len(HEADER) + offset
            buf[:, start : start + raw.shape[-1]] = raw
        return Messages.rows(buf)
