"""How the project's compiled code is compiled: three kinds of numba function.

A cold numba compile is paid by every new user, CI run and fresh worker, so the kind of
each function is chosen for compile time as much as for run time (measured by
``benchmarks/bench_compile.py``):

* :func:`kernel`: an ordinary compiled function with its own machine code. Entry points
  called from Python, and big, rarely taken paths (Lemke, Murty, the planning of a
  take-off) called from the hot loop. (An optional path that most configurations never
  take, such as the θ-method, is a :class:`sim.entries.PointerEntry` instead.)
* :func:`inlined`: typed once by numba, then inlined by LLVM at every call site
  (``forceinline``, LLVM's ``alwaysinline``) and optimised there, in the caller's module
  (its own library skips LLVM's module passes: :class:`_InlinedCompiler`). The hot
  leaves and the control law: the call costs nothing at run time, and, unlike numba-IR
  inlining, the function is not re-typed in each caller.
* :func:`expanded`: numba-IR inlining (``inline="always"``): the body is re-typed in its
  caller. Only for code that must be typed in the caller, such as the unpacking of the
  packed buffers into views, and for thin orchestration with a single call site.

Every kind sets its flags explicitly, since numba otherwise inherits them from whichever
caller compiles a function first. Every kind is compiled without numba's reference-counting
runtime (``_nrt=False``): the
hot loop allocates nothing, and its array views (:func:`sim.layout.buf_view`) carry no
reference count (a reference-counted hot loop was measured 5-10x slower). Only
``parallel=True`` kernels (numba's thread pool) keep the runtime.
"""

from __future__ import annotations

import contextlib
import os
import threading

from numba import njit
from numba.core import codegen as _codegen
from numba.core import compiler as _compiler
from numba.core import typed_passes as _typed_passes
from numba.core.compiler_machinery import LoweringPass as _LoweringPass
from numba.core.compiler_machinery import register_pass as _register_pass

__all__ = ["kernel", "inlined", "expanded", "compile_notice", "compile_in_background",
           "compile_callees"]


def kernel(fn):
    """A compiled function with its own machine code (cached on disk). ``forceinline`` is
    off explicitly: numba would otherwise inherit it from an :func:`inlined` caller and
    inline, for instance, Lemke's method into every step."""
    return njit(cache=True, _nrt=False, forceinline=False)(fn)


def inlined(fn):
    """A compiled function that LLVM inlines at every call site (typed once). Its own
    library skips LLVM's module passes (:class:`_InlinedCompiler`)."""
    return njit(cache=True, _nrt=False, forceinline=True, pipeline_class=_InlinedCompiler)(fn)


def expanded(fn):
    """A function whose numba IR is inlined into (and typed in) each caller."""
    return njit(cache=True, _nrt=False, inline="always")(fn)


# -- the module passes of an inlined function's own library are deferred to its callers --
# numba compiles an inlined function into a library of its own and finalises it: it links
# in the callees' libraries and runs LLVM's module passes (a cheap and a full O3 pipeline)
# on the whole, then emits machine code. Every caller links that library in and runs the
# module passes again, on everything. Since every call of an inlined function from
# compiled code is inlined, and so optimised in the caller, the passes on its own library
# are work done twice over, at every level of the call tree. They are skipped there: the
# library still gets numba's function passes and its machine code (called only from
# Python, e.g. by the tests, where the call's overhead dominates), and the callers' module
# passes, with the callee inlined, are what make the fast code (docs/compile.md, measured).

_DEFER = "_cgym_defer_module_passes"


@_register_pass(mutates_CFG=False, analysis_only=True)
class _DeferModulePasses(_LoweringPass):
    """Before lowering: create the function's library (as numba's lowering would) and mark
    it, so that its finalisation skips the module passes."""

    _name = "cgym_defer_module_passes"

    def __init__(self):
        _LoweringPass.__init__(self)

    def run_pass(self, state):
        if state.library is None:
            state.library = state.targetctx.codegen().create_library(
                state.func_id.func_qualname)
            state.library.enable_object_caching()
        setattr(state.library, _DEFER, True)
        return False


class _InlinedCompiler(_compiler.CompilerBase):
    """numba's nopython pipeline with :class:`_DeferModulePasses` before the lowering."""

    def define_pipelines(self):
        pm = _compiler.DefaultPassBuilder.define_nopython_pipeline(self.state)
        pm.add_pass_after(_DeferModulePasses, _typed_passes.IRLegalization)
        pm.finalize()
        return [pm]


def _optimize_final_module(self, _numba_passes=_codegen.CPUCodeLibrary._optimize_final_module):
    if not getattr(self, _DEFER, False):
        _numba_passes(self)


if not getattr(_codegen.CPUCodeLibrary._optimize_final_module, "_cgym", False):
    _optimize_final_module._cgym = True
    _codegen.CPUCodeLibrary._optimize_final_module = _optimize_final_module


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


def _in_cache(dispatcher, sig) -> bool:
    """Whether numba's on-disk cache holds ``dispatcher`` for the argument types ``sig``
    (loaded into the dispatcher if so)."""
    if sig in dispatcher.overloads:
        return True
    cres = dispatcher._cache.load_overload(sig, dispatcher.targetctx)
    if cres is None:
        return False
    dispatcher.add_overload(cres)
    return True


def compile_in_background(calls):
    """Compile the kernels of ``calls`` (``(dispatcher, args)`` pairs: the arguments of a
    future call, typed now) into numba's on-disk cache in a child process, so that this
    process can compile something else meanwhile (on a cold cache: the closed loop). The
    call itself then loads the cached code. Returns the
    :class:`sim.entries.BackgroundCompile`, or ``None`` when every kernel is cached already
    or background compiles are off (``CGYM_BACKGROUND_COMPILE=0``)."""
    import pickle
    import tempfile

    from numba import typeof

    from sim.entries import BackgroundCompile

    if not BackgroundCompile.enabled():
        return None
    todo = []
    for dispatcher, args in calls:
        sig = tuple(typeof(a) for a in args)
        if not _in_cache(dispatcher, sig):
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
    stop (no lowering and no LLVM for ``py_func``).

    For splitting a big compile between processes: a child compiles the callees of one
    half of a body (:func:`controllers.entries.compile_law_half`) while the parent compiles
    those of the other half; the body's own compile then finds them compiled (in memory, or
    in the on-disk cache that the child filled)."""
    from numba.core import compiler, typed_passes
    from numba.core.compiler_machinery import FunctionPass, register_pass
    from numba.core.registry import cpu_target

    pipeline = _typing_only_pipeline(compiler, typed_passes, FunctionPass, register_pass)
    flags = compiler.Flags()
    flags.nrt = False
    flags.no_cpython_wrapper = True
    flags.no_cfunc_wrapper = True
    with contextlib.suppress(_TypingDone):
        compiler.compile_extra(cpu_target.typing_context, cpu_target.target_context, py_func,
                               tuple(argtypes), None, flags, {}, pipeline_class=pipeline)


class _TypingDone(Exception):
    pass


_PIPELINE = []


def _typing_only_pipeline(compiler, typed_passes, FunctionPass, register_pass):
    """numba's untyped pipeline and type inference, then a pass that stops the compile."""
    if _PIPELINE:
        return _PIPELINE[0]

    @register_pass(mutates_CFG=False, analysis_only=True)
    class _StopAfterTyping(FunctionPass):
        _name = "cgym_stop_after_typing"

        def __init__(self):
            FunctionPass.__init__(self)

        def run_pass(self, state):
            raise _TypingDone()

    class _TypingOnly(compiler.CompilerBase):
        def define_pipelines(self):
            pm = compiler.DefaultPassBuilder.define_untyped_pipeline(self.state)
            pm.add_pass(typed_passes.NopythonTypeInference, "nopython frontend")
            pm.add_pass(_StopAfterTyping, "stop after typing")
            pm.finalize()
            return [pm]

    _PIPELINE.append(_TypingOnly)
    return _TypingOnly
