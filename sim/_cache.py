"""Keep numba's on-disk cache consistent across source edits.

numba keys a cached kernel on the modification time of the file that defines it, not on
the files of the kernels it inlines. Our hot loops inline kernels from several modules
(and packages), so an edit to ``sim/model.py`` would otherwise leave stale machine code
for ``sim/simulator.py``'s loops. At import, :func:`purge_stale` hashes the sources that
the compiled code depends on and, when the hash changed, deletes the package's
``*.nbi``/``*.nbc`` cache files (cheap: one read of a few source files).

The cache files live where numba puts them, which is not always the package's
``__pycache__``: with ``NUMBA_CACHE_DIR`` set (clusters, containers) numba writes to
``$NUMBA_CACHE_DIR/<package dir name>_<sha1 of its path>``, and to a user-wide cache
directory when ``__pycache__`` is not writable. :func:`numba_cache_dir` asks numba's own
cache locators (in numba's order) which directory it uses for the package, and the purge
and its stamp are keyed on that directory.
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_STAMP = "sources.sha256"


def _digest(dirs) -> str:
    """Hash of the sources that compiled code can depend on: the modules that use numba,
    directly or through the decorators of :mod:`sim.jit` (a module without it, such as a
    CLI or plotting module, cannot change machine code)."""
    h = hashlib.sha256()
    for d in dirs:
        for f in sorted(Path(d).glob("*.py")):
            data = f.read_bytes()
            if (b"from numba" not in data and b"import numba" not in data
                    and b"sim.jit" not in data):
                continue
            h.update(f.name.encode())
            h.update(data)
    return h.hexdigest()


def _probe():  # a function for numba's cache locators to locate (never called)
    pass


def numba_cache_dir(package_dir) -> Path:
    """The directory in which numba caches the kernels of the modules in ``package_dir``.

    numba chooses it per source file with its cache locators (``NUMBA_CACHE_DIR`` first,
    then the in-tree ``__pycache__`` if writable, then a user-wide directory); all the
    files of one directory share it. Falls back to numba's documented rule for
    ``NUMBA_CACHE_DIR`` (or ``__pycache__``) if the locators cannot be asked.
    """
    pkg = Path(package_dir).resolve()
    source = next(iter(sorted(pkg.glob("*.py"))), pkg / "__init__.py")
    try:
        from numba.core.caching import CacheImpl

        for cls in CacheImpl._locator_classes:
            locator = cls.from_function(_probe, str(source))
            if locator is not None:
                return Path(locator.get_cache_path())
    except Exception:  # a private numba API: fall back to the rule below
        pass
    cache_dir = os.environ.get("NUMBA_CACHE_DIR", "")
    if cache_dir:
        sub = str(pkg)
        return Path(cache_dir) / f"{pkg.name}_{hashlib.sha1(sub.encode()).hexdigest()}"
    return pkg / "__pycache__"


def purge_stale(package_dir, depends_on=()) -> bool:
    """Delete ``package_dir``'s numba cache files if any source they depend on changed.

    The cache files and the stamp (the hash of the sources they were compiled from) are
    in :func:`numba_cache_dir`, the directory numba actually uses for the package.
    Returns True if files were deleted. Never raises (a read-only install keeps its cache).
    """
    try:
        pkg = Path(package_dir)
        cache = numba_cache_dir(pkg)
        digest = _digest([pkg, *map(Path, depends_on)])
        stamp = cache / _STAMP
        if stamp.exists() and stamp.read_text() == digest:
            return False
        removed = False
        if cache.is_dir():
            for f in cache.iterdir():
                if f.suffix in (".nbi", ".nbc"):
                    f.unlink(missing_ok=True)
                    removed = True
        cache.mkdir(parents=True, exist_ok=True)
        tmp = cache / f"{_STAMP}.{os.getpid()}"
        tmp.write_text(digest)
        os.replace(tmp, stamp)
        return removed
    except OSError:
        return False
