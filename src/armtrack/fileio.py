"""Small I/O helpers shared by every module that writes files.

Outputs are written atomically: to a temporary file in the destination's
folder, flushed, fsync-ed, then renamed over the target, so a reader never
sees half a file and a crash leaves the old file (or none) in place.
"""

from __future__ import annotations

import os
import tempfile
import tomllib
from pathlib import Path

from armtrack.errors import InputError

__all__ = ["atomic_write_bytes", "atomic_write_text", "read_toml", "safe_join", "describe", "path_kind"]


def describe(v) -> str:
    """How a parsed TOML value is named in error messages ("string 'x'", "array of 3", ...)."""
    if isinstance(v, bool):
        return f"boolean {str(v).lower()}"
    if isinstance(v, str):
        from armtrack.errors import _short
        return f"string {_short(repr(v), 80)}"
    if isinstance(v, list):
        return f"array of {len(v)}"
    if isinstance(v, dict):
        return "table"
    return type(v).__name__


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _umask()


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and return the path.

    The file gets ordinary permissions (0666 minus the umask), not the 0600
    of the temporary file it is written through.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def read_toml(path) -> dict:
    """Parse a TOML file, turning every failure into one clear :class:`InputError`."""
    p = Path(path)
    kind = path_kind(path)
    if kind is None:
        raise InputError("file not found", file=str(path))
    if kind == "dir":
        raise InputError("expected a TOML file, got a directory", file=str(path))
    try:
        raw = p.read_bytes()
    except OSError as e:
        raise InputError(f"cannot read: {e.strerror}", file=str(path)) from None
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError("expected UTF-8 text", file=str(path)) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InputError(f"invalid TOML: {e}", file=str(path)) from None
    except RecursionError:
        # tomllib parses nested arrays / inline tables recursively.
        raise InputError("invalid TOML: arrays or tables nested too deeply", file=str(path)) from None
    except ValueError as e:
        # int() refuses integers of more than sys.get_int_max_str_digits() (4300) digits.
        raise InputError(f"invalid TOML: {e}", file=str(path)) from None


def path_kind(path) -> str | None:
    """``"file"``, ``"dir"``, ``"other"`` or ``None`` (nothing there) for a user-given path.

    A path the operating system refuses to look at (a name too long, no
    permission, a NUL byte) is an :class:`InputError` naming it, never an
    ``OSError`` traceback.
    """
    p = Path(path)
    try:
        st = p.stat()
    except FileNotFoundError:
        return None
    except NotADirectoryError:
        return None
    except ValueError as e:  # embedded NUL byte
        raise InputError(f"invalid path: {e}", file=str(path)) from None
    except OSError as e:
        raise InputError(f"cannot access this path: {e.strerror}", file=str(path)) from None
    import stat as _stat
    if _stat.S_ISDIR(st.st_mode):
        return "dir"
    if _stat.S_ISREG(st.st_mode):
        return "file"
    return "other"



def safe_join(root, name) -> Path:
    """``root / name`` resolved, refusing a name that leaves ``root``.

    Names taken from user files (a scenario's ``name``, a sweep's run ids)
    must not write outside the output directory: ``..``, absolute paths and
    symbolic links pointing out are an :class:`InputError`.
    """
    base = Path(root).resolve()
    try:
        p = (base / str(name)).resolve()
    except (OSError, ValueError) as e:
        raise InputError(f"invalid name {name!r}: {e}", file=str(root)) from None
    if p != base and base not in p.parents:
        raise InputError(f"the name {name!r} leaves the output directory {base}", file=str(root))
    return p
