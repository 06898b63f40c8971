"""Keep Numba's on-disk cache honest across files.

Numba keys a cached function by its *own* source file only (numba issue
#1833): a kernel that calls a jitted function of another module keeps the
machine code it compiled against the old callee after that module changes.
:func:`guard` closes the gap: called at the end of a module whose kernels
call kernels elsewhere, it hashes the source of those other modules (with the
Numba and armtrack versions) and, when the hash differs from the one stamped
beside the module's cache, flushes the cache index of every cached dispatcher
of the module before anything has run.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

__all__ = ["guard", "dependency_hash"]


def dependency_hash(*modules) -> str:
    """SHA-256 of the source files of ``modules`` plus the Numba and armtrack versions."""
    import numba

    from armtrack import __version__

    h = hashlib.sha256(f"numba {numba.__version__}; armtrack {__version__}".encode())
    for m in modules:
        f = getattr(m, "__file__", None)
        h.update(str(getattr(m, "__name__", m)).encode())
        if f:
            try:
                h.update(Path(f).read_bytes())
            except OSError:
                h.update(b"unreadable")
    return h.hexdigest()


def guard(namespace: dict, *deps) -> bool:
    """Flush the caches of the jitted functions in ``namespace`` when ``deps`` changed.

    Parameters
    ----------
    namespace : dict
        ``globals()`` of the calling module.
    *deps : module
        The modules whose jitted functions this module's kernels call.

    Returns
    -------
    bool
        True when the caches were flushed (the dependencies changed or no stamp existed).
    """
    from numba.core.registry import CPUDispatcher

    name = namespace.get("__name__", "")
    disp = [v for v in namespace.values()
            if isinstance(v, CPUDispatcher) and getattr(v, "_cache", None) is not None
            and getattr(v.py_func, "__module__", None) == name and hasattr(v._cache, "_cache_path")]
    if not disp:
        return False
    want = dependency_hash(*deps)
    stamp = Path(disp[0]._cache._cache_path) / f"{name.rsplit('.', 1)[-1]}.deps.sha256"
    try:
        if stamp.read_text().strip() == want:
            return False
    except OSError:
        pass
    for d in disp:
        try:
            d._cache.flush()
        except OSError:
            pass  # a read-only cache: Numba recompiles in memory
    try:
        stamp.parent.mkdir(parents=True, exist_ok=True)
        tmp = stamp.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(want)
        os.replace(tmp, stamp)
    except OSError:
        pass
    return True
