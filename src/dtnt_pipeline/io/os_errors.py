"""One-line messages for operating-system errors (a full disk, no permission) naming the file and the fix."""

from __future__ import annotations

import errno

_FIXES = {
    errno.ENOSPC: "free some space on that disk or choose another output directory, then run the command again",
    errno.EDQUOT: "free some of your quota or choose another output directory, then run the command again",
    errno.EACCES: "check the permissions of that path or choose another one",
    errno.EROFS: "that file system is read-only: choose another output directory",
    errno.ENOENT: "check the path",
}


def os_error_message(exc: OSError) -> str:
    """ "cannot write FILE: REASON: FIX" (FILE where the error names one)."""
    where = f" {exc.filename}" if exc.filename else ""
    reason = exc.strerror or type(exc).__name__
    fix = _FIXES.get(exc.errno or 0, "check the path and the disk")
    return f"cannot use{where}: {reason}: {fix}"
