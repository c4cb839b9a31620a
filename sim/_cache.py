"""Keep numba's on-disk cache consistent across source edits.

numba keys a cached kernel on the modification time of the file that defines it, not on
the files of the kernels it inlines. Our hot loops inline kernels from several modules
(and packages), so an edit to ``sim/model.py`` would otherwise leave stale machine code
for ``sim/simulator.py``'s loops. At import, :func:`purge_stale` hashes the sources that
the compiled code depends on and, when the hash changed, deletes the package's
``*.nbi``/``*.nbc`` cache files (cheap: one read of a few source files).
"""

from __future__ import annotations

import hashlib
import os
from pathlib import Path

_STAMP = "sources.sha256"


def _digest(dirs) -> str:
    """Hash of the sources that compiled code can depend on: the modules that use numba
    (a module without it, such as a CLI or plotting module, cannot change machine code)."""
    h = hashlib.sha256()
    for d in dirs:
        for f in sorted(Path(d).glob("*.py")):
            data = f.read_bytes()
            if b"from numba" not in data and b"import numba" not in data:
                continue
            h.update(f.name.encode())
            h.update(data)
    return h.hexdigest()


def purge_stale(package_dir, depends_on=()) -> bool:
    """Delete ``package_dir``'s numba cache files if any source they depend on changed.

    Returns True if files were deleted. Never raises (a read-only install keeps its cache).
    """
    try:
        pkg = Path(package_dir)
        cache = pkg / "__pycache__"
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
        cache.mkdir(exist_ok=True)
        tmp = cache / f"{_STAMP}.{os.getpid()}"
        tmp.write_text(digest)
        os.replace(tmp, stamp)
        return removed
    except OSError:
        return False
