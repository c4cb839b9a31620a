"""sim.jit on a numba that it does not patch: the fallback to numba's own ``njit``.

sim.jit's compile-time patches replace private methods of numba (sim/_jit_patches.py).
When one of the internals they use is missing, when numba's version is outside the tested
window, or with ``CGYM_NUMBA_FALLBACK=1``, the package must still import and compute the
same numbers, only with slower cold compiles, and say so once. Each run of the fallback
here is a fresh interpreter with a numba cache of its own, so the default cache of the
other tests is left alone.
"""

from __future__ import annotations

import ast
import hashlib
import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import sim.jit
from sim import ArmConfig, PDLaw, SimConfig, Simulator, Wall
from sim.jit import callee, inlined, kernel

ROOT = Path(__file__).resolve().parent.parent
WARNING = "sim.jit compiles with numba's own pipeline"


def _python(code: str, cache_dir: Path, *, fallback: str | None) -> tuple[dict, str]:
    """Run ``code`` in a fresh interpreter with the numba cache ``cache_dir`` (and
    ``CGYM_NUMBA_FALLBACK=fallback``); returns the JSON object it prints last and stderr."""
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache_dir), CGYM_QUIET_COMPILE="1",
               PYTHONPATH=str(ROOT))
    env.pop("CGYM_NUMBA_FALLBACK", None)
    if fallback is not None:
        env["CGYM_NUMBA_FALLBACK"] = fallback
    out = subprocess.run([sys.executable, "-c", code], env=env, cwd=ROOT,
                         capture_output=True, text=True, timeout=900)
    assert out.returncode == 0, out.stderr[-3000:]
    return json.loads(out.stdout.strip().splitlines()[-1]), out.stderr


# -- the names that the patches use are the names that sim.jit checks ---------------------

def _checked_names():
    entries = set(sim.jit.NUMBA_INTERNALS)
    tails = {e.split(":")[1].replace("#", ".").rsplit(".", 1)[-1] for e in entries}
    return entries, tails


def test_every_numba_internal_of_the_patches_is_in_the_checked_list():
    """An AST scan of sim/_jit_patches.py: every attribute taken from a numba module it
    imports, and every private attribute it reads on any object, is one of
    sim.jit.NUMBA_INTERNALS (or leads to one), so that a rename in numba is caught at
    import and not in the middle of a compile."""
    tree = ast.parse((ROOT / "sim" / "_jit_patches.py").read_text())
    entries, tails = _checked_names()
    aliases = {}        # local name -> "module:" (a module) or "module:attr"
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and (
                node.module.startswith(("numba", "llvmlite"))):
            for a in node.names:
                full = f"{node.module}.{a.name}"
                try:
                    is_module = importlib.util.find_spec(full) is not None
                except ModuleNotFoundError:     # the parent is a module, not a package
                    is_module = False
                aliases[a.asname or a.name] = f"{full}:" if is_module else \
                    f"{node.module}:{a.name}"
    own = {"_cgym"}     # the marker it sets on its replacement of a numba method
    unchecked = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id in aliases and not aliases[node.id].endswith(":"):
            name = aliases[node.id]
            if name.split(":")[1] not in {"njit"} and not any(
                    e == name or e.startswith(name + ".") for e in entries):
                unchecked.add(name)
        if not isinstance(node, ast.Attribute):
            continue
        chain, root = [node.attr], node.value
        while isinstance(root, ast.Attribute):
            chain.insert(0, root.attr)
            root = root.value
        if isinstance(root, ast.Name) and root.id in aliases:
            base = aliases[root.id]
            name = base + ".".join(chain) if base.endswith(":") else f"{base}.{'.'.join(chain)}"
            if name.split(":")[0] == "numba.core.config":
                continue            # numba.config.DISABLE_JIT: public
            if not any(e == name or e.startswith(name + ".") or name.startswith(e + ".")
                       for e in entries):
                unchecked.add(name)
        elif (node.attr.startswith("_") and not node.attr.startswith("__")
              and node.attr not in own and node.attr not in tails):
            unchecked.add(f"<object>.{node.attr}")
    assert not unchecked, (f"sim/_jit_patches.py uses numba internals that sim.jit does not "
                           f"check at import (add them to NUMBA_INTERNALS): {sorted(unchecked)}")


def test_a_missing_internal_is_reported_and_a_present_one_is_not():
    missing = sim.jit.missing_numba_internals([
        "numba.core.codegen:CPUCodeLibrary._optimize_final_module",
        "numba.core.codegen:CPUCodeLibrary#_final_module",
        "numba.core.codegen:CPUCodeLibrary._optimize_final_module_renamed",
        "numba.core.codegen:CPUCodeLibrary#_no_such_attribute",
        "numba.core.no_such_module:Anything",
    ])
    assert missing == ["numba.core.codegen:CPUCodeLibrary._optimize_final_module_renamed",
                       "numba.core.codegen:CPUCodeLibrary#_no_such_attribute",
                       "numba.core.no_such_module:Anything"]
    assert (sim.jit.FALLBACK_REASON is None) == sim.jit.PATCHED


# -- the fallback computes the same numbers ------------------------------------------------

@inlined
def _probe_leaf(x, y):
    return x * y - 1.0 / (x + 2.0)


@callee
def _probe_callee(x, k):
    s = 0.0
    for j in range(k):
        s += (x + j) ** 2 / (1.0 + j)
    return s


@kernel
def _probe_caller(x):
    s = 0.0
    for k in range(5):
        s += _probe_leaf(x + k, 0.5) + _probe_callee(x, k + 1)
    return s


_PROBE = (
    "import json, sim.jit\n"
    "from tests.test_jit_fallback import _probe_caller, _probe_leaf, _probe_callee\n"
    "print(json.dumps({'patched': sim.jit.PATCHED,\n"
    "                  'caller': _probe_caller(0.25).hex(),\n"
    "                  'leaf': _probe_leaf(1.5, 0.5).hex(),\n"
    "                  'callee': _probe_callee(1.5, 4).hex(),\n"
    "                  'hits': sum(_probe_caller.stats.cache_hits.values())}))\n")


def test_the_two_modes_share_a_cache_directory_without_reading_each_others_entries(tmp_path):
    """Patched, then the fallback, then patched again, in one numba cache: the fallback
    does not meet the patched kind's "cgym-ir" entries (which numba's own loader refuses),
    warns once, and every run gives the same bits; the last run loads its kernel from the
    cache."""
    first, err1 = _python(_PROBE, tmp_path, fallback=None)
    stock, err2 = _python(_PROBE, tmp_path, fallback="1")
    again, err3 = _python(_PROBE, tmp_path, fallback=None)
    assert first["patched"] and again["patched"] and not stock["patched"]
    for key in ("caller", "leaf", "callee"):
        assert first[key] == stock[key] == again[key], key
    assert again["hits"] == 1
    assert WARNING not in err1 + err3
    assert err2.count(WARNING) == 1 and "CGYM_NUMBA_FALLBACK=1" in err2, err2[-2000:]
    assert "NumbaFallbackWarning" in err2


def test_a_renamed_internal_or_an_untested_numba_falls_back_and_says_why(tmp_path):
    """What a future numba would do, played on this one: an internal removed before the
    import (as a rename would), or a version outside sim.jit.TESTED_NUMBA, gives the
    fallback with a warning that names the cause, and the same bits;
    ``CGYM_NUMBA_FALLBACK=0`` keeps the patches on an untested version with every name."""
    # an internal that only the patches use (numba's own pipelines do without it)
    renamed = ("from numba.core import compiler_machinery\n"
               "del compiler_machinery.PassManager.add_pass_after\n")
    newer = "import numba\nnumba.__version__ = '0.99.0'\n"
    patched, _ = _python(_PROBE, tmp_path, fallback=None)
    gone, err_gone = _python(renamed + _PROBE, tmp_path, fallback=None)
    late, err_late = _python(newer + _PROBE, tmp_path, fallback=None)
    forced, err_forced = _python(newer + _PROBE, tmp_path, fallback="0")
    assert patched["patched"] and forced["patched"]
    assert not gone["patched"] and not late["patched"]
    assert "lacks 1 of the internals that they replace or call: numba.core." \
           "compiler_machinery:PassManager.add_pass_after" in err_gone, err_gone[-2000:]
    assert "numba 0.99.0 is not one they were tested on (0.60 to 0.68" in err_late
    assert err_gone.count(WARNING) == err_late.count(WARNING) == 1
    assert WARNING not in err_forced
    for key in ("caller", "leaf", "callee"):
        assert patched[key] == gone[key] == late[key] == forced[key], key


def _pd_floor_digest() -> str:
    """sha256 of 3000 steps of the two-link arm under a PD law that pushes it into the
    floor (impacts, the LCP, the constrained phase) and of 200 single steps after it."""
    s = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.7), Wall.x_max(0.7)],
                  SimConfig(h=1e-3))
    s.reset(theta=[0.9, -1.6])
    traj = s.run(PDLaw(kp=60.0, kd=4.0, theta_ref=(0.2, -0.9)), n_steps=3000,
                 record_every=1)
    assert traj.impact.any()
    h = hashlib.sha256()
    for a in (traj.t, traj.theta, traj.dtheta, traj.P, traj.impact):
        h.update(np.ascontiguousarray(a).tobytes())
    for _ in range(200):
        rep = s.step([3.0, -2.0])
        h.update(s.theta.tobytes() + s.dtheta.tobytes() + rep.P.tobytes())
    return h.hexdigest()


def test_the_fallback_gives_the_simulator_bitwise_the_same_trajectory(tmp_path):
    """The simulator's compiled step (its inlined model, integrator and LCP, and the LCP's
    callees, Murty's and Lemke's methods) compiled by numba's own pipeline from an empty
    cache: bitwise the trajectory of the patched build, and one warning."""
    code = ("import json, sim.jit\n"
            "from tests.test_jit_fallback import _pd_floor_digest\n"
            "print(json.dumps({'patched': sim.jit.PATCHED, 'digest': _pd_floor_digest()}))\n")
    stock, err = _python(code, tmp_path, fallback="1")
    assert not stock["patched"]
    assert stock["digest"] == _pd_floor_digest()
    assert err.count(WARNING) == 1, err[-2000:]


@pytest.mark.slow
def test_the_fallback_gives_the_closed_loop_the_golden_trajectory(tmp_path):
    """The whole closed loop ([MB08] law and plant) compiled by numba's own pipeline from
    an empty cache (about 80 s here, against about 22 s patched) is bitwise the golden
    file's run (tests/test_mismatch.py)."""
    code = ("import json, sim.jit\n"
            "from controllers.scenarios import run_scenario\n"
            "from tests.test_mismatch import pairwise_sum\n"
            "res = run_scenario('floor', cycles=1)\n"
            "print(json.dumps({'patched': sim.jit.PATCHED,\n"
            "    'theta_last': [float(x).hex() for x in res.trace.theta[-1]],\n"
            "    'V_sum': pairwise_sum(res.trace.V).hex(),\n"
            "    'lam': [c['lambda_I'] for c in res.cycle_table()]}))\n")
    stock, err = _python(code, tmp_path, fallback="1")
    golden = json.loads((ROOT / "tests" / "data" / "golden_closed_loop.json").read_text())
    assert not stock["patched"] and err.count(WARNING) == 1
    assert stock["theta_last"] == golden["floor"]["theta_last"]
    assert stock["V_sum"] == golden["floor"]["V_sum"]
    assert stock["lam"] == golden["floor"]["lam"]


def _plus_one(x):
    return x + 1


def test_a_pointer_entry_whose_cache_probe_breaks_still_loads(monkeypatch):
    """Issue 30 part 2: PointerEntry.is_cached reads numba's private CFunc state. If a
    numba moves it, the probe reports "not cached" (with one RuntimeWarning) and load()
    compiles through numba's public cfunc: the entry works."""
    from sim import entries

    entry = entries.PointerEntry("cgym_test_probe_entry_v1", entries.flat_signature("i8"),
                                 _plus_one, unavailable=-1)

    def moved(self):
        raise AttributeError("'CFunc' object has no attribute '_cache'")

    monkeypatch.setattr(entries.PointerEntry, "_probe_cache", moved)
    monkeypatch.setattr(entries, "_PROBE_WARNED", False)
    with pytest.warns(RuntimeWarning, match="private CFunc API differs"):
        assert entry.is_cached() is False
    assert not entry.loaded
    address = entry.load()
    assert address != 0 and entry.loaded
    import ctypes

    assert ctypes.CFUNCTYPE(ctypes.c_int64, ctypes.c_int64)(address)(41) == 42
