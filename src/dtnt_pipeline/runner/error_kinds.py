"""Stable kinds for exceptions a hostile input can raise anywhere in a reader (instead of "unexpected")."""

from __future__ import annotations

_KINDS: tuple[tuple[type[BaseException], str, str], ...] = (
    (OverflowError, "bad_value", "a number is too large"),
    (RecursionError, "undecodable", "the input is nested too deeply to decode"),
    (UnicodeError, "bad_encoding", "the text is not in the expected encoding (UTF-8)"),
    (IsADirectoryError, "not_a_file", "a directory was found where a file is expected"),
    (PermissionError, "unreadable", "the file cannot be read (permission denied)"),
    (MemoryError, "too_large", "the input needs more memory than is available"),
)


def error_kind(exc: BaseException) -> str | None:
    """The kind of a known input-caused exception, or None (a bug: recorded as "unexpected")."""
    return next((kind for cls, kind, _ in _KINDS if isinstance(exc, cls)), None)


def error_reason(exc: BaseException) -> str:
    """A sentence for a known input-caused exception."""
    what = next((reason for cls, _, reason in _KINDS if isinstance(exc, cls)), type(exc).__name__)
    detail = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    return f"{what} ({detail})" if detail else what
