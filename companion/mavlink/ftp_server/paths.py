"""Path confinement: client paths mapped into the server's root (or refused), the regular-file
and room checks, and directory listings that show nothing from outside root."""

from __future__ import annotations

import errno as errno_codes
import os
from pathlib import Path

from ..ftp_protocol import MAX_DATA, ErrorCode
from .nak import Nak, nak_for_oserror

TEMP_PREFIX = ".ftp-upload-"  # hidden, refused as a client path, skipped in listings


class RootJail:
    """Every path a client names, confined to ``root`` (an existing, resolved directory)."""

    def __init__(self, root: Path) -> None:
        self.root = root

    def parse(self, raw: bytes, *, allow_root: bool = False) -> Path:
        """A client path → a path inside root, or NAK. Leading '/' means root (see
        :mod:`companion.mavlink.ftp`)."""
        raw = raw.rstrip(b"\0")  # MAVSDK counts the C string's terminator in size
        if b"\0" in raw:
            raise Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "NUL inside a path")
        try:
            text = raw.decode("utf-8")
        except UnicodeDecodeError:
            raise Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "path is not UTF-8") from None
        parts = [p for p in text.split("/") if p not in ("", ".")]
        if any(p == ".." for p in parts):
            raise Nak(ErrorCode.FILE_PROTECTED, why="'..' in a path")
        if any(p.startswith(TEMP_PREFIX) for p in parts):
            raise Nak(ErrorCode.FILE_PROTECTED, why="an upload in progress")
        if not parts and not allow_root:
            raise Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "empty path")
        path = self.root.joinpath(*parts)
        self.check_inside(path)
        return path

    def check_inside(self, path: Path) -> None:
        """Refuse a path that resolves (through symlinks) outside root."""
        try:
            resolved = path.resolve(strict=False)
        except (OSError, RuntimeError):  # symlink loop and the like
            raise Nak(ErrorCode.FILE_PROTECTED, why="unresolvable path") from None
        if resolved != self.root and self.root not in resolved.parents:
            raise Nak(ErrorCode.FILE_PROTECTED, why="outside root")

    def existing_file(self, raw: bytes) -> Path:
        """The regular file ``raw`` names, or NAK (a FIFO would block open() for ever)."""
        path = self.parse(raw)
        if not path.exists():
            raise Nak(ErrorCode.FILE_NOT_FOUND)
        if path.is_dir():
            raise Nak(ErrorCode.FAIL_ERRNO, errno_codes.EISDIR)
        if not path.is_file():
            raise Nak(ErrorCode.FAIL_ERRNO, errno_codes.EINVAL, "not a regular file")
        return path

    def count_entries(self) -> int:
        """Files and directories under root, every level, symlinks not followed; uploads in
        progress (temp files) not counted: they are bounded by the session limit."""
        count = 0
        for _folder, dirs, files in os.walk(self.root):
            count += len(dirs) + sum(not f.startswith(TEMP_PREFIX) for f in files)
        return count

    def check_room(self, new_name: Path, max_entries: int) -> None:
        """NAK ENOSPC if making ``new_name`` (which does not exist yet) would put more than
        ``max_entries`` entries under root."""
        if new_name.exists() or new_name.is_symlink():
            return  # replacing, not adding
        if self.count_entries() >= max_entries:
            raise Nak(
                ErrorCode.FAIL_ERRNO,
                errno_codes.ENOSPC,
                f"{max_entries} files and directories already stored",
            )

    def list_entries(self, directory: Path) -> list[bytes]:
        """PX4 ``_workList`` entries, sorted so an offset means the same entry every time:
        ``F<name>\\t<size>\\0`` or ``D<name>\\0``; hidden: uploads in progress, anything that
        resolves outside root, anything else than files and directories, and names too long
        to fit one reply."""
        try:
            children = sorted(directory.iterdir(), key=lambda p: p.name)
        except OSError as err:
            raise nak_for_oserror(err) from None
        entries = []
        for child in children:
            entry = self._list_entry(child)
            if entry is not None and len(entry) <= MAX_DATA:
                entries.append(entry)
        return entries

    def _list_entry(self, child: Path) -> bytes | None:
        if child.name.startswith(TEMP_PREFIX):
            return None
        try:
            self.check_inside(child)
            name = child.name.encode("utf-8")
            if child.is_dir():
                return b"D" + name + b"\0"
            if child.is_file():
                return b"F" + name + b"\t" + str(child.stat().st_size).encode() + b"\0"
        except (Nak, OSError, UnicodeEncodeError):
            pass
        return None
