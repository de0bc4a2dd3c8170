"""The daemon's event log: one JSON object per line, for every state change and decision.

Each record carries ``time`` (Unix seconds, to line it up with the .tlog), ``mono``
(time.monotonic(), the executor's clock), ``event`` and the event's fields. Events can also
be forwarded to listeners (the daemon turns the important ones into STATUSTEXT).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

log = logging.getLogger("companion.daemon")

Listener = Callable[[dict[str, Any]], None]


def _jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return _jsonable(value.tolist())
    if isinstance(value, (str, int, bool)) or value is None:
        return value
    return str(value)


class EventLog:
    """Thread-safe JSON-lines writer; keeps the records in memory too (for status and tests)."""

    def __init__(self, path: str | Path | None = None) -> None:
        self.path = None if path is None else Path(path)
        self._file = None
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "a", encoding="utf-8")
        self._lock = threading.Lock()
        self.records: list[dict[str, Any]] = []
        self._listeners: list[Listener] = []

    def subscribe(self, listener: Listener) -> None:
        self._listeners.append(listener)

    def emit(self, event: str, **fields: Any) -> dict[str, Any]:
        record = {"time": time.time(), "mono": time.monotonic(), "event": event, **_jsonable(fields)}
        with self._lock:
            self.records.append(record)
            if self._file is not None:
                self._file.write(json.dumps(record, allow_nan=False) + "\n")
                self._file.flush()
        log.info("%s %s", event, {k: v for k, v in record.items() if k not in ("time", "mono", "event")})
        for listener in self._listeners:
            try:
                listener(record)
            except Exception:  # a listener must never stop the executor
                log.exception("event listener failed")
        return record

    def find(self, event: str, **match: Any) -> list[dict[str, Any]]:
        with self._lock:
            return [
                r
                for r in self.records
                if r["event"] == event and all(r.get(k) == v for k, v in match.items())
            ]

    def close(self) -> None:
        with self._lock:
            if self._file is not None:
                self._file.close()
                self._file = None
