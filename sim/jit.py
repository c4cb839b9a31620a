"""How the project's compiled code is compiled: four kinds of numba function.

A cold numba compile is paid by every new user, CI run and fresh worker, so the kind of
each function is chosen for compile time as much as for run time (measured by
``benchmarks/bench_compile.py``):

* :func:`kernel`: an ordinary compiled function with its own machine code. Entry points
  called from Python (the env's step, the simulator's loops, the LCP's residual). (An
  optional path that most configurations never take, such as the θ-method, is a
  :class:`sim.entries.PointerEntry` instead.)
* :func:`inlined`: typed once by numba, then inlined by LLVM at every call site
  (``forceinline``, LLVM's ``alwaysinline``) and optimised there, in the caller's module.
  The hot leaves and the control law: the call costs nothing at run time, and, unlike
  numba-IR inlining, the function is not re-typed in each caller.
* :func:`callee`: a big, rarely taken path that compiled code calls (Lemke, Murty, the
  planning of a take-off): a real call, so that its code is not inlined at each call site.
* :func:`expanded`: numba-IR inlining (``inline="always"``): the body is re-typed in its
  caller. Only for code that must be typed in the caller, such as the unpacking of the
  packed buffers into views, and for thin orchestration with a single call site.

An :func:`inlined` function and a :func:`callee` are compiled for compiled code only: their
callers link their LLVM IR and optimise it in their own module, so their own library skips
LLVM's module passes, has no Python or C wrapper and no machine code, and numba's cache
keeps their IR (:class:`sim._jit_patches._CompiledCodeOnly`; docs/compile.md measures what
this saves). A call from Python (the tests, interactive use) goes to a twin compiled with
numba's Python wrapper on first use.

Every kind sets its flags explicitly, since numba otherwise inherits them from whichever
caller compiles a function first. Every kind is compiled without numba's reference-counting
runtime (``_nrt=False``): the hot loop allocates nothing, and its array views
(:func:`sim.layout.buf_view`) carry no reference count (a reference-counted hot loop was
measured 5-10x slower). Only ``parallel=True`` kernels (numba's thread pool) keep the
runtime.

The compiled-code-only kind and its deferred module passes are a patch of numba's
internals (:mod:`sim._jit_patches`: seven private methods replaced at import, more called),
and save compile time only. The patch is used when every internal it needs exists
(:data:`NUMBA_INTERNALS`) and numba's version lies in :data:`TESTED_NUMBA`. Otherwise, or
with ``CGYM_NUMBA_FALLBACK=1``, :func:`inlined` and :func:`callee` are numba's own
``njit`` with the same flags, the background and split compiles are off, and a
:class:`NumbaFallbackWarning` says once why: the results are bitwise the same, cold
compiles take longer. The fallback's functions are cached under ``<qualname>.stock``,
apart from the patched ones (numba's own cache loader refuses their ``"cgym-ir"``
entries). ``CGYM_NUMBA_FALLBACK=0`` uses the patches on a numba outside
:data:`TESTED_NUMBA` (if its internals are all there). :data:`PATCHED` tells which is used.
"""

from __future__ import annotations

import importlib
import os
import re
import threading
import types as _types
import warnings

import numba
from numba import njit

__all__ = ["kernel", "inlined", "callee", "expanded", "compile_notice", "compile_in_background",
           "compile_callees", "PATCHED", "NumbaFallbackWarning"]


# -- patched or stock: which numba this is ----------------------------------------------

#: The numba versions (major, minor), first and last, on whose internals the patches were
#: tested: 0.60.0 (the floor, by .ci/floors) and 0.68.1.
TESTED_NUMBA = ((0, 60), (0, 68))

#: Every numba internal that :mod:`sim._jit_patches` replaces (the first seven) or uses,
#: as ``"module:attribute.path"``; ``"module:Class#attr"`` is an attribute that the
#: ``__init__`` of the class (or of a base) sets on each instance.
NUMBA_INTERNALS = (
    # replaced
    "numba.core.codegen:CPUCodeLibrary._optimize_final_module",
    "numba.core.codegen:CPUCodeLibrary._finalize_final_module",
    "numba.core.codegen:CPUCodeLibrary.serialize_using_object_code",
    "numba.core.codegen:CPUCodeLibrary._unserialize",
    "numba.core.caching:Cache.load_overload",
    "numba.core.compiler:CompileResult._find_referenced_environments",
    "numba.core.cpu:CPUContext.get_executable",
    # used
    "numba.core.codegen:CPUCodeLibrary._finalize_dynamic_globals",
    "numba.core.codegen:CPUCodeLibrary._verify_declare_only_symbols",
    "numba.core.codegen:CPUCodeLibrary._get_module_for_linking",
    "numba.core.codegen:CPUCodeLibrary.enable_object_caching",
    "numba.core.codegen:CPUCodeLibrary._finalized",
    "numba.core.codegen:CPUCodeLibrary#_final_module",
    "numba.core.codegen:CPUCodeLibrary#_shared_module",
    "numba.core.codegen:JITCPUCodegen.create_library",
    "numba.core.caching:Cache._load_overload",
    "numba.core.caching:Cache._guard_against_spurious_io_errors",
    "numba.core.caching:NullCache",
    "numba.core.compiler:CompilerBase",
    "numba.core.compiler:DefaultPassBuilder.define_nopython_pipeline",
    "numba.core.compiler:DefaultPassBuilder.define_untyped_pipeline",
    "numba.core.compiler:Flags.nrt",
    "numba.core.compiler:Flags.no_cpython_wrapper",
    "numba.core.compiler:Flags.no_cfunc_wrapper",
    "numba.core.compiler:compile_extra",
    "numba.core.compiler_machinery:LoweringPass",
    "numba.core.compiler_machinery:FunctionPass",
    "numba.core.compiler_machinery:register_pass",
    "numba.core.compiler_machinery:PassManager.add_pass_after",
    "numba.core.typed_passes:IRLegalization",
    "numba.core.typed_passes:NopythonTypeInference",
    "numba.core.funcdesc:FunctionDescriptor.lookup_module",
    "numba.core.registry:CPUDispatcher",
    "numba.core.registry:cpu_target",
    "numba.core.dispatcher:Dispatcher.enable_caching",
    "numba.core.dispatcher:Dispatcher.add_overload",
    "numba.core.dispatcher:Dispatcher#_cache",
    "numba.core.dispatcher:Dispatcher#targetctx",
    "numba.core.runtime:rtsys.initialize",
    "numba._dynfunc:make_function",
    "llvmlite.binding:parse_bitcode",
)


class NumbaFallbackWarning(RuntimeWarning):
    """The installed numba is not one that :mod:`sim.jit`'s compile-time patches can be
    used on: its functions are compiled by numba's own pipeline (the same results, slower
    cold compiles)."""


def missing_numba_internals(names=NUMBA_INTERNALS) -> list[str]:
    """The entries of ``names`` (in the form of :data:`NUMBA_INTERNALS`) that the
    installed numba lacks."""
    missing = []
    for name in names:
        module_name, path = name.split(":")
        path, _, instance_attr = path.partition("#")
        try:
            obj = importlib.import_module(module_name)
            for part in path.split("."):
                obj = getattr(obj, part)
        except (ImportError, AttributeError):
            missing.append(name)
            continue
        if instance_attr:
            inits = [vars(cls).get("__init__") for cls in getattr(obj, "__mro__", ())]
            if not any(instance_attr in f.__code__.co_names for f in inits
                       if hasattr(f, "__code__")):
                missing.append(name)
    return missing


def _numba_version() -> tuple[int, int] | None:
    m = re.match(r"(\d+)\.(\d+)", numba.__version__)
    return (int(m.group(1)), int(m.group(2))) if m else None


def _fallback_reason() -> str | None:
    """Why the patches are not used (``None``: they are)."""
    wanted = os.environ.get("CGYM_NUMBA_FALLBACK", "")
    if wanted == "1":
        return "CGYM_NUMBA_FALLBACK=1 is set"
    missing = missing_numba_internals()
    if missing:
        return (f"numba {numba.__version__} lacks {len(missing)} of the internals that they "
                f"replace or call: {', '.join(missing)}")
    version, (first, last) = _numba_version(), TESTED_NUMBA
    if wanted != "0" and not (version is not None and first <= version <= last):
        return (f"numba {numba.__version__} is not one they were tested on "
                f"({first[0]}.{first[1]} to {last[0]}.{last[1]}; CGYM_NUMBA_FALLBACK=0 "
                f"uses them anyway)")
    return None


#: Why sim.jit does not patch numba, or ``None`` when it does.
FALLBACK_REASON = _fallback_reason()
#: Whether the compile-time patches of numba (:mod:`sim._jit_patches`) are used.
PATCHED = FALLBACK_REASON is None

if PATCHED:
    from sim import _jit_patches
else:
    warnings.warn(
        f"complementarity-gym: sim.jit compiles with numba's own pipeline, without its "
        f"compile-time patches of numba's internals, since {FALLBACK_REASON}. The results "
        f"are the same; only cold compiles take longer.", NumbaFallbackWarning, stacklevel=1)


def _stock(fn, forceinline: bool):
    """The fallback of :func:`inlined` and :func:`callee`: numba's ``njit`` with the same
    flags, cached under ``<qualname>.stock``, apart from the patched kind's entries."""
    if numba.config.DISABLE_JIT:
        return fn
    copy = _types.FunctionType(fn.__code__, fn.__globals__, fn.__name__, fn.__defaults__,
                               fn.__closure__)
    copy.__qualname__ = f"{fn.__qualname__}.stock"
    copy.__module__ = fn.__module__
    copy.__doc__ = fn.__doc__
    return njit(cache=True, _nrt=False, forceinline=forceinline)(copy)


# -- the four kinds ----------------------------------------------------------------------

def kernel(fn):
    """A compiled function with its own machine code, called from Python (cached on disk).
    ``forceinline`` is off explicitly: numba would otherwise inherit it from an
    :func:`inlined` caller."""
    return njit(cache=True, _nrt=False, forceinline=False)(fn)


def inlined(fn):
    """A compiled function that LLVM inlines at every call site (typed once). Its own
    library skips LLVM's module passes, has no Python or C wrapper and no machine code: a
    call from Python goes to a twin compiled with the wrapper on first use
    (:mod:`sim._jit_patches`; without :data:`PATCHED`, numba's ``njit(forceinline=True)``)."""
    if PATCHED:
        return _jit_patches.compiled_code_only(fn, forceinline=True)
    return _stock(fn, forceinline=True)


def callee(fn):
    """A big, rarely taken path called from compiled code (a real call, not inlined: the
    planning of a take-off, Murty's and Lemke's methods). Like :func:`inlined`, it has no
    wrapper and no machine code of its own: its callers link its LLVM IR and optimise it
    in their module. A call from Python goes to a twin (without :data:`PATCHED`, numba's
    ``njit``)."""
    if PATCHED:
        return _jit_patches.compiled_code_only(fn, forceinline=False)
    return _stock(fn, forceinline=False)


def expanded(fn):
    """A function whose numba IR is inlined into (and typed in) each caller."""
    return njit(cache=True, _nrt=False, inline="always")(fn)


class compile_notice:
    """Say on stderr that numba is compiling, when the first call of ``dispatcher`` (a
    numba dispatcher, or a :class:`sim.entries.PointerEntry` being loaded) in this
    process takes longer than ``after`` seconds (a cold cache: a new install, CI, a fresh
    worker), so that a wait of seconds to minutes does not look like a hang. Calls after
    the first, and a first call that loads the cache, say nothing.

    ``with compile_notice(run_loop, "the closed loop's driver"): ...``
    """

    def __init__(self, dispatcher, what: str, after: float = 2.0):
        self.dispatcher = dispatcher
        self.what = what
        self.after = after
        self._timer = None

    def _say(self):
        import sys

        sys.stderr.write(
            f"complementarity-gym: numba is compiling {self.what} for this machine (first "
            f"use; cached on disk, so later starts take about a second)...\n")
        sys.stderr.flush()

    def __enter__(self):
        ready = getattr(self.dispatcher, "loaded", None)   # a sim.entries.PointerEntry
        if ready is None:
            ready = bool(self.dispatcher.overloads)
        if not ready and os.environ.get("CGYM_QUIET_COMPILE") != "1":
            self._timer = threading.Timer(self.after, self._say)
            self._timer.daemon = True
            self._timer.start()
        return self

    def __exit__(self, *exc):
        if self._timer is not None:
            self._timer.cancel()
        return False


def compile_in_background(calls):
    """Compile the kernels of ``calls`` (``(dispatcher, args)`` pairs: the arguments of a
    future call, typed now) into numba's on-disk cache in a child process, so that this
    process can compile something else meanwhile (on a cold cache: the closed loop). The
    call itself then loads the cached code. Returns the
    :class:`sim.entries.BackgroundCompile`, or ``None`` when every kernel is cached already
    or background compiles are off (``CGYM_BACKGROUND_COMPILE=0``, or not :data:`PATCHED`:
    the probe of the cache is one of the patched internals)."""
    import pickle
    import tempfile

    from numba import typeof

    from sim.entries import BackgroundCompile

    if not PATCHED or not BackgroundCompile.enabled():
        return None
    todo = []
    for dispatcher, args in calls:
        sig = tuple(typeof(a) for a in args)
        if not _jit_patches.in_cache(dispatcher, sig):
            todo.append((dispatcher.py_func.__module__, dispatcher.py_func.__name__, sig))
    if not todo:
        return None
    fd, path = tempfile.mkstemp(prefix="cgym-compile-", suffix=".pkl")
    with os.fdopen(fd, "wb") as f:
        pickle.dump(todo, f)
    job = BackgroundCompile("sim.jit:_compile_listed", (path,), priority=10)
    if job.start() is None:
        os.unlink(path)
        return None
    return job


def _compile_listed(path: str) -> None:
    """The child of :func:`compile_in_background`: compile each listed kernel (cached)."""
    import importlib
    import pickle

    try:
        with open(path, "rb") as f:
            todo = pickle.load(f)
    finally:
        os.unlink(path)
    for module, name, sig in todo:
        getattr(importlib.import_module(module), name).compile(sig)


def compile_callees(py_func, argtypes) -> None:
    """Compile (into numba's cache) every compiled function that ``py_func`` calls, for
    the argument types ``argtypes`` (numba types), without compiling ``py_func`` itself:
    numba's front end up to type inference, which compiles each callee it types, then
    stop (no lowering and no LLVM for ``py_func``). Without :data:`PATCHED`, nothing: the
    callees are then compiled with ``py_func``'s caller.

    For splitting a big compile between processes: a child compiles the callees of one
    half of a body (:func:`controllers.entries.compile_law_half`) while the parent compiles
    those of the other half; the body's own compile then finds them compiled (in memory, or
    in the on-disk cache that the child filled)."""
    if PATCHED:
        _jit_patches.compile_callees(py_func, argtypes)
