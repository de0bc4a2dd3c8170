"""MAVLink FTP's wire format (FILE_TRANSFER_PROTOCOL, message 110), shared by the server
(:mod:`companion.mavlink.ftp`) and the upload client (:mod:`companion.mavlink.ftp_client`):
PX4's ``PayloadHeader`` (``src/modules/mavlink/mavlink_ftp.h``), the opcodes (numbers from
pymavlink's ``mavftp``), the NAK error codes and the file CRC32.
"""

from __future__ import annotations

import os
import struct
import zlib
from dataclasses import dataclass
from enum import IntEnum

os.environ.setdefault("MAVLINK20", "1")
from pymavlink import mavftp  # noqa: E402

HEADER = struct.Struct("<HBBBBBBI")  # PX4 mavlink_ftp.h PayloadHeader, packed, little endian
HEADER_LEN = HEADER.size  # 12
MAX_DATA = 239  # kMaxDataLength = 251 - sizeof(PayloadHeader)
PAYLOAD_LEN = HEADER_LEN + MAX_DATA  # FILE_TRANSFER_PROTOCOL.payload is uint8_t[251]


class Opcode(IntEnum):
    """PX4 ``MavlinkFTP::Opcode`` (kCmd*, kRsp*), the numbers from pymavlink's ``mavftp``."""

    NONE = mavftp.OP_None
    TERMINATE_SESSION = mavftp.OP_TerminateSession
    RESET_SESSIONS = mavftp.OP_ResetSessions
    LIST_DIRECTORY = mavftp.OP_ListDirectory
    OPEN_FILE_RO = mavftp.OP_OpenFileRO
    READ_FILE = mavftp.OP_ReadFile
    CREATE_FILE = mavftp.OP_CreateFile
    WRITE_FILE = mavftp.OP_WriteFile
    REMOVE_FILE = mavftp.OP_RemoveFile
    CREATE_DIRECTORY = mavftp.OP_CreateDirectory
    REMOVE_DIRECTORY = mavftp.OP_RemoveDirectory
    OPEN_FILE_WO = mavftp.OP_OpenFileWO
    TRUNCATE_FILE = mavftp.OP_TruncateFile
    RENAME = mavftp.OP_Rename
    CALC_FILE_CRC32 = mavftp.OP_CalcFileCRC32
    BURST_READ_FILE = mavftp.OP_BurstReadFile
    ACK = mavftp.OP_Ack
    NAK = mavftp.OP_Nack


class ErrorCode(IntEnum):
    """NAK codes in ``data[0]`` (PX4 ``MavlinkFTP::ErrorCode``, mavlink.io FTP error codes)."""

    NONE = 0
    FAIL = 1
    FAIL_ERRNO = 2
    INVALID_DATA_SIZE = 3
    INVALID_SESSION = 4
    NO_SESSIONS_AVAILABLE = 5
    EOF = 6
    UNKNOWN_COMMAND = 7
    FILE_EXISTS = 8
    FILE_PROTECTED = 9
    FILE_NOT_FOUND = 10


def crc32(data: bytes, value: int = 0) -> int:
    """The CRC32 of MAVLink FTP's CalcFileCRC32: PX4/NuttX ``crc32part`` (reflected 0xEDB88320,
    start 0, no final XOR — mavlink.io "MAVLink CRC"), which MAVSDK's ``Crc32`` matches.

    zlib's crc32 is the same table with the value inverted on the way in and out, so
    ``zlib.crc32(data, ~v) ^ ~0`` continues a crc32part value ``v``.
    """
    return zlib.crc32(data, value ^ 0xFFFFFFFF) ^ 0xFFFFFFFF


@dataclass
class FtpPayload:
    """One FILE_TRANSFER_PROTOCOL payload, request or reply."""

    seq_number: int = 0
    session: int = 0
    opcode: int = 0
    size: int = 0
    req_opcode: int = 0
    burst_complete: int = 0
    offset: int = 0
    data: bytes = b""  # all 239 bytes for a request as received; the reply's data otherwise

    @classmethod
    def unpack(cls, payload: bytes) -> FtpPayload:
        """Parse at least a header (MAVLink 2 trims trailing zeros, so shorter is zero-filled)."""
        payload = bytes(payload).ljust(PAYLOAD_LEN, b"\0")
        seq, session, opcode, size, req_opcode, burst, _pad, offset = HEADER.unpack_from(payload)
        return cls(seq, session, opcode, size, req_opcode, burst, offset, payload[HEADER_LEN:PAYLOAD_LEN])

    def pack(self) -> bytes:
        """251 bytes: header, data, zero padding."""
        head = HEADER.pack(
            self.seq_number & 0xFFFF,
            self.session & 0xFF,
            self.opcode & 0xFF,
            self.size & 0xFF,
            self.req_opcode & 0xFF,
            self.burst_complete & 0xFF,
            0,
            self.offset & 0xFFFFFFFF,
        )
        return (head + self.data[:MAX_DATA]).ljust(PAYLOAD_LEN, b"\0")

    @property
    def body(self) -> bytes:
        """The request's meaningful data: ``data[:size]``."""
        return self.data[: self.size]
