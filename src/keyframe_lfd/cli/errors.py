"""What counts as bad input, and an error in one line."""

from __future__ import annotations

#: Exceptions that mean bad input (an argument, a file, a folder): ``error: ...``, exit status
#: 2. Other ``OSError`` and ``RuntimeError`` (a full disk, no OpenGL) exit with 1; anything else
#: is a bug and shows its traceback.
BAD_INPUT = (
    ValueError,
    FileNotFoundError,
    FileExistsError,
    IsADirectoryError,
    NotADirectoryError,
    PermissionError,
)


def _message(exc: BaseException) -> str:
    """One line naming what went wrong (and the file, for an OSError)."""
    if isinstance(exc, OSError) and exc.filename is not None and exc.strerror:
        return f"{exc.filename}: {exc.strerror}"
    return _one_line(str(exc) or type(exc).__name__)


def _one_line(text: str) -> str:
    return " ".join(text.split())
