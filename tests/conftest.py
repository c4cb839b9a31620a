"""Shared closed-loop runs of the [MB08] controller tests.

A 20-cycle scenario run costs ~1-2 s once numba has compiled the loop (the first call in a
cold cache compiles for ~60 s). Several test modules look at the same runs (phases,
forces, Lyapunov jumps, transition lengths), so each (scenario, h, cycles, log_every) is
simulated at most once per session and shared, read-only, through :func:`scenario_run`.
"""

from __future__ import annotations

import functools

import pytest

#: cycles of a shared run unless asked otherwise
CYCLES = 20

#: trace sampling of the shared runs [s]: 2 ms, so that 20 cycles (200.2 s) fit in the
#: trace's 200 000 rows (at the default 1 ms the last take-off would be cut off)
TRACE_DT = 2e-3


@functools.cache
def _run(name: str, h: float, cycles: int, log_every: int | None):
    from controllers.scenarios import run_scenario

    if log_every is None:
        log_every = max(1, round(TRACE_DT / h))
    return run_scenario(name, cycles=cycles, h=h, log_every=log_every)


@pytest.fixture(scope="session")
def scenario_run():
    """``scenario_run(name, h, cycles=20, log_every=None)``: a cached
    :class:`controllers.closed_loop.ClosedLoopResult` (do not modify it); ``log_every=None``
    samples the trace every :data:`TRACE_DT`."""

    def get(name: str, h: float, cycles: int = CYCLES, log_every: int | None = None):
        return _run(name, float(h), int(cycles), log_every)

    return get


@pytest.fixture
def cold_python(tmp_path):
    """``run(code) -> dict``: run ``code`` in a fresh interpreter at the repository root
    with an empty numba cache (``tmp_path``, the same for every call of one test: the second
    call sees what the first compiled) and background compiles on; returns the JSON object
    that the code prints last."""
    import json
    import os
    import subprocess
    import sys

    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path), CGYM_QUIET_COMPILE="1")
    env.pop("CGYM_BACKGROUND_COMPILE", None)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

    def run(code: str, timeout: float = 900.0) -> dict:
        out = subprocess.run([sys.executable, "-c", code], env=env, cwd=root,
                             capture_output=True, text=True, timeout=timeout)
        assert out.returncode == 0, out.stderr[-2000:]
        return json.loads(out.stdout.strip().splitlines()[-1])

    return run
