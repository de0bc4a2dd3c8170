"""Telemetry log (.tlog) writer: the format MAVProxy, QGC and pymavlink's mavlogdump read.

Each record is an 8-byte big-endian timestamp (microseconds since the Unix epoch) followed
by the raw MAVLink packet bytes. Records of both directions go into the same file.
"""

from __future__ import annotations

import struct
import threading
import time
from pathlib import Path
from typing import BinaryIO

_STAMP = struct.Struct(">Q")


class TlogWriter:
    """Append-only .tlog writer, safe to share between links and threads."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file: BinaryIO | None = open(self.path, "ab")
        self._lock = threading.Lock()
        self.records = 0

    def write(self, packet: bytes, unix_time: float | None = None) -> None:
        stamp = int((time.time() if unix_time is None else unix_time) * 1e6)
        with self._lock:
            if self._file is None:
                return
            self._file.write(_STAMP.pack(stamp))
            self._file.write(packet)
            self.records += 1

    def flush(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.flush()

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None

    def __enter__(self) -> TlogWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
