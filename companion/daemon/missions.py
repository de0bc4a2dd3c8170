"""Stored missions: what arrived in ``mission_dir``, whether it is valid, and its plan.

A file that arrives by MAVLink FTP is validated with the mission loader and planned (files
put into the folder by other means are listed, but not planned until uploaded); the outcome is kept per file name so a ground station can ask for it and start
it. The most recent mission that planned feasibly is the selected one (MAV_CMD_MISSION_START
starts it); MAV_CMD_DO_SET_MISSION_CURRENT selects another stored one by its index in
:meth:`MissionStore.names`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from companion.mission import Mission, MissionError, load_mission
from companion.plan.planner import Plan


@dataclass
class StoredMission:
    name: str  # file name inside mission_dir
    state: str  # "planning" | "ready" | "invalid" | "rejected"
    reason: str = ""
    mission: Mission | None = None
    plan: Plan | None = None


class MissionStore:
    """Thread-safe catalogue of ``mission_dir`` (see module docstring)."""

    SUFFIXES = (".yaml", ".yml")

    def __init__(self, root: Path) -> None:
        self.root = root
        self.root.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._entries: dict[str, StoredMission] = {}
        self._generation: dict[str, int] = {}
        self.selected: str | None = None

    def names(self) -> list[str]:
        """Mission files in ``mission_dir``, sorted: the indices DO_SET_MISSION_CURRENT uses."""
        return sorted(p.name for p in self.root.iterdir() if p.suffix in self.SUFFIXES and p.is_file())

    def get(self, name: str) -> StoredMission | None:
        with self._lock:
            return self._entries.get(name)

    def intake(self, path: Path, plan: Callable[[Mission], Plan]) -> StoredMission:
        """Validate and plan one file (blocking: call it from a worker thread)."""
        name = path.name
        with self._lock:
            self._generation[name] = generation = self._generation.get(name, 0) + 1
            self._entries[name] = StoredMission(name, "planning")
        try:
            mission = load_mission(path)
        except MissionError as err:
            entry = StoredMission(name, "invalid", str(err).splitlines()[0].replace(str(path), name, 1))
        else:
            try:
                result = plan(mission)
            except Exception as err:  # the daemon's plan() raises MissionRejected with its reason
                entry = StoredMission(name, "rejected", str(err), mission)
            else:
                entry = StoredMission(name, "ready", "", mission, result)
        with self._lock:
            if self._generation[name] != generation:
                return entry  # a newer upload of the same name arrived meanwhile: it decides
            self._entries[name] = entry
            if entry.state == "ready":
                self.selected = name
        return entry

    def select(self, index: int) -> StoredMission:
        """Select the ``index``-th stored mission; raises LookupError saying why not."""
        names = self.names()
        if not 0 <= index < len(names):
            raise LookupError(f"no mission {index}: {len(names)} stored")
        entry = self.get(names[index])
        if entry is None or entry.state != "ready":
            raise LookupError(f"{names[index]} is {'not planned' if entry is None else entry.state}")
        with self._lock:
            self.selected = entry.name
        return entry

    def selected_entry(self) -> StoredMission | None:
        with self._lock:
            return None if self.selected is None else self._entries.get(self.selected)
