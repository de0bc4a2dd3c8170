"""The NAK a request handler raises, and the OSError -> NAK mapping PX4 uses."""

from __future__ import annotations

import errno as errno_codes

from ..ftp_protocol import ErrorCode


class Nak(Exception):
    """Raised by a handler to answer NAK ``code`` (with ``errno`` for FailErrno)."""

    def __init__(self, code: ErrorCode, err: int = 0, why: str = "") -> None:
        super().__init__(why or code.name)
        self.code = code
        self.errno = err


def nak_for_oserror(err: OSError) -> Nak:
    """PX4 ``_process_request``: EEXIST → FileExists, ENOENT → FileNotFound, else FailErrno."""
    if err.errno == errno_codes.EEXIST:
        return Nak(ErrorCode.FILE_EXISTS, why=str(err))
    if err.errno == errno_codes.ENOENT:
        return Nak(ErrorCode.FILE_NOT_FOUND, why=str(err))
    return Nak(ErrorCode.FAIL_ERRNO, (err.errno or errno_codes.EIO) & 0xFF, str(err))
