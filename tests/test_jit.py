"""The compile policy of :mod:`sim.jit`: every hot kernel is compiled without numba's
reference-counting runtime (explicitly, so that it is never inherited from a caller), the
runtime-free array views alias the packed buffers, and a cold first call says so."""

from __future__ import annotations

import glob
import importlib
import os
import pkgutil
import time
from pathlib import Path

import numpy as np
import pytest
from numba import njit
from numba.core.registry import CPUDispatcher

import controllers
import envs
import sim
import sim.jit
from sim import ArmConfig, SimConfig, Simulator, Wall
from sim.jit import compile_notice, kernel
from sim.layout import buf_view

if sim.jit.PATCHED:
    from sim import _jit_patches as patches

#: The tests of the compile-time patches of numba (sim/_jit_patches.py), which a numba
#: that sim.jit does not patch (its fallback: tests/test_jit_fallback.py) skips.
needs_patches = pytest.mark.skipif(not sim.jit.PATCHED,
                                   reason=f"sim.jit does not patch numba here: "
                                          f"{sim.jit.FALLBACK_REASON}")


def _dispatchers():
    out = []
    for pkg in (sim, controllers, envs):
        for info in pkgutil.iter_modules(pkg.__path__):
            mod = importlib.import_module(f"{pkg.__name__}.{info.name}")
            for name, obj in vars(mod).items():
                if isinstance(obj, CPUDispatcher) and obj.py_func.__module__ == mod.__name__:
                    out.append((f"{mod.__name__}.{name}", obj))
    return out


def test_every_kernel_declares_no_refcount_runtime_except_thread_pool_kernels():
    """numba inherits ``_nrt`` from whichever caller compiles a function first; a kernel
    that does not set it can end up reference-counted (measured 5-10x slower)."""
    found = _dispatchers()
    assert len(found) > 60, "the scan found too few kernels: the test would be vacuous"
    bad = [name for name, d in found
           if not d.targetoptions.get("parallel") and d.targetoptions.get("_nrt") is not False]
    assert bad == [], f"kernels without an explicit _nrt=False (use sim.jit): {bad}"
    parallel = [name for name, d in found if d.targetoptions.get("parallel")]
    assert parallel, "the thread-pool kernels were not found"


def _leaf_py(x, y):
    return 2.0 * x * y + 1.0 / (x + 3.0)


def _caller_py(x):
    s = 0.0
    for k in range(4):
        s += _leaf_uncached(x + k, 0.5)
    return s


if sim.jit.PATCHED:
    _INLINED_OPTIONS = dict(_nrt=False, forceinline=True,
                            pipeline_class=patches._InlinedCompiler)
    _leaf_uncached = njit(cache=False, **_INLINED_OPTIONS)(_leaf_py)
    _caller_uncached = njit(cache=False, _nrt=False, forceinline=False)(_caller_py)


@needs_patches
def test_every_inlined_function_defers_its_module_passes():
    """sim.jit's inlined kind compiles with the pipeline that skips LLVM's module passes
    on the function's own library (docs/compile.md): every forceinline kernel must use
    it, or its library is optimised twice over."""
    found = [(name, d) for name, d in _dispatchers() if d.targetoptions.get("forceinline")]
    assert len(found) > 40, "the scan found too few inlined functions"
    bad = [name for name, d in found
           if d._compiler.pipeline_class is not patches._InlinedCompiler]
    assert bad == [], f"inlined functions compiled with numba's own pipeline: {bad}"


@needs_patches
def test_the_module_passes_run_in_the_caller_only_and_the_leaf_is_inlined(monkeypatch):
    """An inlined leaf's library skips the module passes; the caller's library runs them
    with the leaf linked in and inlines it (no call to it is left), and both give Python's
    result bit for bit."""
    numba_passes = patches._optimize_final_module.__defaults__[0]
    ran = []

    def recording(library):
        ran.append(library.name)
        numba_passes(library)

    monkeypatch.setattr(patches._optimize_final_module, "__defaults__", (recording,))
    expected = sum(_leaf_py(0.25 + k, 0.5) for k in range(4))
    assert _caller_uncached(0.25) == expected
    assert _leaf_uncached(1.5, 0.5) == _leaf_py(1.5, 0.5)
    names = " ".join(ran)
    assert "_caller_py" in names, f"the caller's module passes did not run: {ran}"
    assert "_leaf_py" not in names, f"the leaf's own library was optimised: {ran}"
    (llvm_ir,) = _caller_uncached.inspect_llvm().values()
    calls = [ln for ln in llvm_ir.splitlines() if "call" in ln and "_leaf_py" in ln]
    assert calls == [], f"the leaf was not inlined into its caller: {calls[:2]}"


def _small_leaf_py(x, y):
    return x * y - 1.0 / (x + 2.0)


def _big_callee_py(x, k):
    s = 0.0
    for j in range(k):
        s += (x + j) ** 2
    return s


def _compiled_only_caller_py(x):
    s = 0.0
    for k in range(3):
        s += _small_leaf(x + k, 0.5) + _big_callee(x, k + 1)
    return s


if sim.jit.PATCHED:
    _small_leaf = patches.compiled_code_only(_small_leaf_py, forceinline=True, cache=False)
    _big_callee = patches.compiled_code_only(_big_callee_py, forceinline=False, cache=False)
    _compiled_only_caller = njit(cache=False, _nrt=False, forceinline=False)(
        _compiled_only_caller_py)


@needs_patches
def test_a_compiled_code_only_function_has_no_wrapper_no_machine_code_and_a_python_twin():
    """sim.jit's inlined and callee kinds are compiled for compiled code only (no Python
    wrapper, no machine code, cached as LLVM IR); their callers link the IR and get
    Python's result bit for bit, and a call from Python goes to a twin with a wrapper."""
    expected = sum(_small_leaf_py(0.25 + k, 0.5) + _big_callee_py(0.25, k + 1)
                   for k in range(3))
    assert _compiled_only_caller(0.25) == expected
    for d, name in ((_small_leaf, "_small_leaf_py"), (_big_callee, "_big_callee_py")):
        (cres,) = d.overloads.values()
        library = cres.library
        assert getattr(library, patches._IR_ONLY, False), name
        # no machine code: the execution engine does not know the function
        assert library.get_pointer_to_function(cres.fndesc.llvm_func_name) == 0, name
        fn = library._get_module_for_linking().get_function(cres.fndesc.mangled_name)
        assert not fn.is_declaration, name
        # numba's cache stores the IR, and reads it back as a library to link
        state = library.serialize_using_object_code()
        assert state[1] == patches._IR_KIND
        again = library.codegen.unserialize_library(state)
        assert getattr(again, patches._IR_ONLY, False)
        assert str(again._get_module_for_linking().get_function(cres.fndesc.mangled_name)) \
            == str(fn)
        assert d.targetoptions["no_cpython_wrapper"] is True
    # Python calls: the twin, with numba's wrapper, compiled on the first call
    assert _small_leaf(1.5, 0.5) == _small_leaf_py(1.5, 0.5)
    assert _big_callee(1.5, 4) == _big_callee_py(1.5, 4)
    twin = _small_leaf.python_twin()
    assert twin is _small_leaf.python_twin()
    assert "no_cpython_wrapper" not in twin.targetoptions
    assert twin.py_func.__qualname__ == "_small_leaf_py.python"
    (twin_cres,) = twin.overloads.values()
    assert not getattr(twin_cres.library, patches._IR_ONLY, False)


@needs_patches
def test_every_inlined_function_and_callee_is_compiled_for_compiled_code_only():
    """Every forceinline function of the packages, and the callees (Lemke, Murty, the
    take-off's planning), are sim.jit's compiled-code-only kind: numba's Python wrapper and
    the machine code of each would be compiled for nothing (docs/compile.md)."""
    found = _dispatchers()
    inlined = [name for name, d in found if d.targetoptions.get("forceinline")]
    assert len(inlined) > 40, "the scan found too few inlined functions"
    bad = [name for name, d in found if d.targetoptions.get("forceinline")
           and not isinstance(d, patches._CompiledCodeOnly)]
    assert bad == [], f"inlined functions compiled with numba's wrappers: {bad}"
    callees = {name.rsplit(".", 1)[1] for name, d in found
               if isinstance(d, patches._CompiledCodeOnly)
               and not d.targetoptions.get("forceinline")}
    assert {"lcp_lemke", "lcp_murty", "plan_release", "takeoff_coefficients"} <= callees


@needs_patches
def test_no_compiled_code_only_library_uses_its_environment():
    """A compiled-code-only library has no environment global in the execution engine
    (sim.jit skips numba's set_env for it), so no function of that kind may read it: no
    function in the IR of the closed loop's callees, as compiled or loaded from the cache,
    names an environment (a Python wrapper does: envs.kernels.observe_row's, for one)."""
    from controllers.entries import compile_law_half, compile_plant_half

    compile_law_half()
    compile_plant_half()
    # each library's IR holds every function it links (its callees' too), so the libraries
    # loaded here cover the closed loop's whole call tree, from a cold or a warm cache
    checked, bad = set(), []
    for name, d in _dispatchers():
        if not isinstance(d, patches._CompiledCodeOnly):
            continue
        for cres in d.overloads.values():
            for fn in cres.library._get_module_for_linking().functions:
                if fn.is_declaration or fn.name in checked:
                    continue
                checked.add(fn.name)
                if "NumbaEnv" in str(fn):
                    bad.append((name, fn.name[:80]))
    assert len(checked) > 30, f"only {len(checked)} compiled functions were checked"
    assert bad == []


@needs_patches
def test_closed_loop_body_is_typed_once_and_has_no_machine_code_of_its_own():
    """One compiled closed-loop body: typed once, compiled to LLVM IR only, and inlined by
    LLVM into the C functions of controllers.entries, so it has no machine code of its own
    to compile (and numba does not re-type it in each C function)."""
    from controllers import loop

    assert isinstance(loop.closed_loop_steps, patches._CompiledCodeOnly)
    assert loop.closed_loop_steps.targetoptions.get("forceinline") is True
    for name in ("control_law", "desired", "apply_events", "detect_events"):
        d = getattr(importlib.import_module("controllers.law"), name)
        assert d.targetoptions.get("forceinline") is True, name


def _cached_bytes(cache) -> int:
    """Bytes of machine code that numba's on-disk cache holds for a compiled function."""
    index = cache._cache_file._index_path
    files = glob.glob(index[:-len(".nbi")] + ".*.nbc")
    assert files, f"no cache entry next to {index}"
    return sum(os.path.getsize(f) for f in files)


def test_drivers_call_the_one_closed_loop_by_address_and_do_not_compile_it():
    """The env step and run_closed_loop's driver call the closed loop through the entry's
    cell and hold no copy of the law and the plant (a copy costs a compile of the closed
    loop per driver, docs/compile.md): their machine code, in numba's cache, is a small
    fraction of the closed loop's."""
    import gymnasium as gym

    from controllers.entries import CLOSED_LOOP, run_loop
    from controllers.scenarios import run_scenario
    from envs import kernels

    env = gym.make("Complementarity/TwoLinkFloor-v0")
    env.reset(seed=0)
    env.step(np.zeros(2))
    run_scenario("floor", cycles=1)
    assert CLOSED_LOOP.loaded

    loop_size = _cached_bytes(CLOSED_LOOP._compiled._cache)
    for driver in (kernels.env_step_row, run_loop):
        assert len(driver.overloads) == 1
        size = _cached_bytes(driver._cache)
        # measured: 585 kB for the two-link closed loop (1.4 MB before its number of links
        # became a constant), 180 kB and 35 kB for these drivers; a driver with its own
        # copy of the loop holds at least the loop's machine code
        assert size < 0.5 * loop_size, (driver.py_func.__name__, size, loop_size)


def test_simulator_kernels_call_the_one_compiled_step_and_do_not_compile_it():
    """Simulator.step/.run and BatchSimulator.step/.run call the Moreau-Jean loop through
    sim.simulator.PLANT_STEPS and hold no copy of the step (each copy cost about 20 s of a cold
    compile, docs/compile.md): their machine code is a small fraction of the step's."""
    from sim import BatchSimulator, PDLaw
    from sim import simulator as S

    s = Simulator(ArmConfig.two_link(), [Wall.floor(e=0.5)], SimConfig(h=1e-3))
    s.reset([0.9, -1.6])
    s.step(np.zeros(2))
    s.run(PDLaw(theta_ref=np.array([0.3, -2.0])), 5)
    b = BatchSimulator(ArmConfig.two_link(), [Wall.floor(e=0.5)], SimConfig(h=1e-3),
                       n_systems=2)
    b.reset([0.9, -1.6])
    b.step(np.zeros((2, 2)))
    b.run(PDLaw(theta_ref=np.array([0.3, -2.0])), 5)
    assert S.PLANT_STEPS.loaded
    step_size = _cached_bytes(S.PLANT_STEPS._compiled._cache)
    for caller in (S._step_packed, S._run_pd_packed, S._step_batch, S._run_pd_batch):
        assert len(caller.overloads) == 1, caller.py_func.__name__
        size = _cached_bytes(caller._cache)
        # measured: 385 kB for the step's loop (253 kB since the θ-method is behind its
        # own entry); 15, 33, 37 and 80 kB for these kernels (the batch ones with numba's
        # thread pool), against 0.33-0.42 MB each when they linked a copy of the step
        assert size < 0.5 * step_size, (caller.py_func.__name__, size, step_size)


class _FakeDispatcher:
    def __init__(self, compiled):
        self.overloads = {"sig": None} if compiled else {}


def test_compile_notice_speaks_only_on_a_slow_first_call(capsys, monkeypatch):
    monkeypatch.delenv("CGYM_QUIET_COMPILE", raising=False)
    with compile_notice(_FakeDispatcher(False), "the test kernel", after=0.05):
        time.sleep(0.3)
    assert "numba is compiling the test kernel" in capsys.readouterr().err
    with compile_notice(_FakeDispatcher(False), "the test kernel", after=5.0):
        pass                                 # fast: nothing said
    with compile_notice(_FakeDispatcher(True), "the test kernel", after=0.05):
        time.sleep(0.3)                      # already compiled in this process
    assert capsys.readouterr().err == ""


@pytest.mark.parametrize("quiet", ["1"])
def test_compile_notice_can_be_silenced(capsys, monkeypatch, quiet):
    monkeypatch.setenv("CGYM_QUIET_COMPILE", quiet)
    with compile_notice(_FakeDispatcher(False), "the test kernel", after=0.01):
        time.sleep(0.1)
    assert capsys.readouterr().err == ""


@kernel
def _buf_views(buf, ibuf):
    v = buf_view(buf, 3, (2, 2))
    k = buf_view(ibuf, 1, (2,))
    v[1, 0] = 7.0
    return v[0, 1] + k[1]


def test_buf_view_is_a_c_contiguous_view_from_an_offset():
    buf = np.arange(10.0)
    ibuf = np.array([5, 6, 7])
    assert _buf_views(buf, ibuf) == buf[4] + 7
    assert buf[5] == 7.0


def test_stale_cache_digest_covers_modules_that_compile_through_sim_jit(tmp_path):
    """A module whose kernels are made with sim.jit's decorators (no ``import numba`` of
    its own) can change machine code: editing it must change the digest that purges the
    package's numba cache (issue 15 met a stale closed loop through this)."""
    from sim._cache import _digest

    (tmp_path / "law.py").write_text("from sim.jit import kernel\nX = 1\n")
    (tmp_path / "cli.py").write_text("import argparse\n")
    before = _digest([tmp_path])
    (tmp_path / "cli.py").write_text("import argparse  # edited\n")
    assert _digest([tmp_path]) == before
    (tmp_path / "law.py").write_text("from sim.jit import kernel\nX = 2\n")
    assert _digest([tmp_path]) != before


@kernel
def _triple(x):
    return 3.0 * x[0]


@needs_patches
def test_compile_in_background_fills_the_cache_that_the_first_call_then_loads(cold_python):
    """On an empty numba cache, compile_in_background() types the future call, compiles the
    kernel in a child process, and the call after wait() is a cache hit, not a compile; a
    cached kernel starts no child."""

    code = (
        "import json, numpy as np\n"
        "from sim.jit import compile_in_background\n"
        "from tests.test_jit import _triple\n"
        "x = np.ones(3)\n"
        "job = compile_in_background([(_triple, (x,))])\n"
        "ok = job.wait() if job is not None else None\n"
        "y = _triple(x)\n"
        "print(json.dumps({'child': job is not None, 'ok': ok, 'y': y,\n"
        "                  'hits': sum(_triple.stats.cache_hits.values()),\n"
        "                  'misses': sum(_triple.stats.cache_misses.values())}))\n")
    cold = cold_python(code)
    assert cold == {"child": True, "ok": True, "y": 3.0, "hits": 1, "misses": 0}
    warm = cold_python(code)
    assert warm["child"] is False and warm["misses"] == 0 and warm["y"] == 3.0


def _append(path: str, tag: str, seconds: float = 0.0) -> None:
    """A background job for the test below: append ``tag:start``, wait, append ``tag``."""
    with open(path, "a") as f:
        f.write(tag + ":start\n")
    time.sleep(seconds)
    with open(path, "a") as f:
        f.write(tag + "\n")


def test_background_jobs_run_one_at_a_time_lowest_priority_first(tmp_path, monkeypatch,
                                                                 capsys):
    """One child runs the jobs in priority order (the job that runs is not interrupted);
    a failing job reports False and the next one still runs; the child exits when the
    queue is empty."""
    from sim.entries import BackgroundCompile, _compiler

    monkeypatch.delenv("CGYM_BACKGROUND_COMPILE", raising=False)
    monkeypatch.delenv("CGYM_QUIET_COMPILE", raising=False)
    monkeypatch.setenv("PYTHONPATH", str(Path(__file__).resolve().parents[1]))
    log = str(tmp_path / "order.txt")
    first = BackgroundCompile("tests.test_jit:_append", (log, "first", 1.0), priority=10)
    late = BackgroundCompile("tests.test_jit:_append", (log, "late"), priority=10)
    urgent = BackgroundCompile("tests.test_jit:_append", (log, "urgent"), priority=0)
    broken = BackgroundCompile("tests.test_jit:_no_such_function", (), priority=5)
    assert first.start() is first and first.running
    deadline = time.monotonic() + 120.0
    while not (Path(log).exists() and "first:start" in Path(log).read_text()):
        assert time.monotonic() < deadline, "the background job did not start"
        time.sleep(0.05)
    for job in (late, urgent, broken):                  # queued while `first` runs
        assert job.start() is job and job.running
    assert [job.wait() for job in (first, late, urgent, broken)] == [True, True, True, False]
    assert "AttributeError" in broken.error and "_no_such_function" in broken.error
    assert "background compile of tests.test_jit:_no_such_function failed" in \
        capsys.readouterr().err
    done = [t for t in Path(log).read_text().split() if not t.endswith(":start")]
    assert done == ["first", "urgent", "late"]
    assert not any(job.running for job in (first, late, urgent, broken))
    assert not _compiler()._queue


def test_a_forked_child_does_not_wait_for_its_parents_background_jobs():
    """After os.fork (e.g. a fork-started vector env worker) the parent's job is not
    running in the child, whose wait returns at once, and a job started in the child runs
    on a compiler of its own."""
    import subprocess
    import sys

    code = (
        "import os, time\n"
        "from sim.entries import BackgroundCompile\n"
        "j = BackgroundCompile('time:sleep', (2,), priority=0); j.start()\n"
        "pid = os.fork()\n"
        "if pid == 0:\n"
        "    t = time.time(); r = j.wait(); dt = time.time() - t\n"
        "    j2 = BackgroundCompile('time:sleep', (0.1,)); j2.start(); r2 = j2.wait()\n"
        "    print('child', r, r2, dt < 1.9, flush=True); os._exit(0)\n"
        "os.waitpid(pid, 0)\n"
        "print('parent', j.wait(), flush=True)\n")
    env = dict(os.environ, CGYM_QUIET_COMPILE="1")
    env.pop("CGYM_BACKGROUND_COMPILE", None)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=Path(__file__).resolve().parents[1], env=env)
    assert out.stdout.split("\n")[:2] == ["child None True True", "parent True"], out


def test_background_compiles_can_be_turned_off(monkeypatch):
    """CGYM_BACKGROUND_COMPILE=0: no child process; the kernels compile at their first
    call, in this process, as before."""
    from sim.entries import BackgroundCompile
    from sim.jit import compile_in_background

    monkeypatch.setenv("CGYM_BACKGROUND_COMPILE", "0")
    job = BackgroundCompile("sim.lcp:load_lcp_entries")
    assert job.start() is None and not job.running and job.wait() is None
    assert compile_in_background([(_triple, (np.ones(3),))]) is None
    assert _triple(np.ones(3)) == 3.0


@needs_patches
def test_a_warm_start_loads_the_cache_without_numbas_registries():
    """A load from numba's cache does not refresh the target context (sim.jit's
    ``_load_overload``): a fresh interpreter with a warm cache makes an env, resets and
    steps it without importing numba's lowering registries or SciPy's linear algebra
    (numba's BLAS check), and the registries still load on the first compile after it."""
    import json
    import subprocess
    import sys

    import gymnasium as gym

    env = gym.make("Complementarity/TwoLinkFloor-v0")  # fills the cache of this run
    env.reset(seed=0)
    env.step(env.action_space.sample())
    code = (
        "import json, sys\n"
        "import gymnasium as gym, numpy as np, envs\n"
        "env = gym.make('Complementarity/TwoLinkFloor-v0')\n"
        "env.reset(seed=0)\n"
        "obs, r, *_ = env.step(env.action_space.sample())\n"
        "loaded = {m: m in sys.modules for m in ('numba.np.arraymath', 'scipy.linalg')}\n"
        "from numba import njit\n"
        "twice = njit(lambda x: np.cos(x) * 2.0)(0.0)\n"
        "print(json.dumps({'loaded': loaded, 'finite': bool(np.isfinite(obs).all()),\n"
        "                  'reward': float(r), 'twice': twice,\n"
        "                  'after': 'numba.np.arraymath' in sys.modules}))\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300, cwd=Path(__file__).resolve().parents[1],
                         env=dict(os.environ, CGYM_QUIET_COMPILE="1"))
    assert out.returncode == 0, out.stderr[-2000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["loaded"] == {"numba.np.arraymath": False, "scipy.linalg": False}, (
        f"a warm start imported {got['loaded']}: something refreshes numba's target "
        "context on a cache load (0.5-1.5 s of a warm start, docs/compile.md)")
    assert got["finite"] and np.isfinite(got["reward"])
    assert got["twice"] == 2.0 and got["after"]  # a compile after it still works
