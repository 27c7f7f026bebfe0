"""One-line messages for operating-system errors (a full disk, no permission) naming the file and the fix.

An OSError from a failed write() names no file; the writers name it (`io.atomic.naming_file`), and the
Arrow writers' errors ("Error writing bytes to file. Detail: [errno 27] File too large") carry their errno in
the text only: `os_error_parts` reads it from there.
"""

from __future__ import annotations

import errno
import re

_FIXES = {
    errno.ENOSPC: "free some space on that disk or choose another output directory, then run the command again",
    errno.EDQUOT: "free some of your quota or choose another output directory, then run the command again",
    errno.EFBIG: "the file size limit was reached (see `ulimit -f`, or the file system's largest file): raise "
    "the limit or choose another output directory, then run the command again",
    errno.EACCES: "check the permissions of that path or choose another one",
    errno.EROFS: "that file system is read-only: choose another output directory",
    errno.ENOENT: "check the path",
}
_ERRNO_IN_TEXT = re.compile(r"\[errno (\d+)\]\s*([^.\n]*)", re.IGNORECASE)


def os_error_parts(exc: OSError) -> tuple[int, str]:
    """(errno or 0, a short reason) of an OSError, the errno read from the text when only the text has it."""
    text = exc.strerror or str(exc)
    match = _ERRNO_IN_TEXT.search(text)
    if match and match.group(2).strip():
        return exc.errno or int(match.group(1)), match.group(2).strip()
    first = text.splitlines()[0] if text else ""
    return exc.errno or 0, first or type(exc).__name__


def os_reason(exc: OSError) -> str:
    """An OSError as "REASON (FILE)", the file where the error names one."""
    _, reason = os_error_parts(exc)
    return f"{reason} ({exc.filename})" if exc.filename else reason


def os_error_message(exc: OSError) -> str:
    """ "cannot use FILE: REASON: FIX" (FILE where the error names one)."""
    code, reason = os_error_parts(exc)
    where = f" {exc.filename}" if exc.filename else ""
    fix = _FIXES.get(code, "check the path and the disk")
    return f"cannot use{where}: {reason}: {fix}"
