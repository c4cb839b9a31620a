"""Writing results: atomic files and the filled part of a trace (used by the evaluation
CLI, :mod:`controllers.evaluate`, and its figures, :mod:`controllers.plots`; neither imports
the other's internals)."""

from __future__ import annotations

import dataclasses
import os
import tempfile
from pathlib import Path

import numpy as np


def _file_mode() -> int:
    """The permissions of a new file under the current umask (mkstemp would give 0600)."""
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


def atomic_write(path: Path, write, mode: str = "wb") -> Path:
    """Call ``write(file)`` on a temporary file next to ``path``, then move it to ``path``."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.chmod(tmp, _file_mode())
        with os.fdopen(fd, mode, **({} if "b" in mode else {"newline": "",
                                                            "encoding": "utf-8"})) as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def filled(result):
    """``result`` with its trace cut to the rows the loop filled (strictly increasing t).

    The compiled loop allocates one row more than it samples in a whole run; the spare row
    stays zero (t = 0) and would draw a line back to the origin.
    """
    t = result.trace.t
    back = np.flatnonzero(np.diff(t) <= 0)
    n = int(back[0]) + 1 if back.size else t.size
    if n == t.size:
        return result
    return dataclasses.replace(result, trace=type(result.trace)(*(a[:n] for a in result.trace)))


__all__ = ["atomic_write", "filled"]
