"""numba's internals, patched for compile time: the machinery behind :mod:`sim.jit`.

:mod:`sim.jit` imports this module only when every numba internal that it replaces or
calls exists (:data:`sim.jit.NUMBA_INTERNALS`) and numba's version is one that it was
tested on; otherwise the compiled functions are numba's own ``njit`` and none of this is
used (:data:`sim.jit.PATCHED`). Importing it replaces seven private methods of numba
(:func:`install`, run once): the deferred module passes, the IR-only libraries and their
cache entries, and the cache load without a refresh of the target context. The
docstring of :mod:`sim.jit` says what each kind of function gets from them;
docs/compile.md measures it. None of this changes the machine code that runs.
"""

from __future__ import annotations

import contextlib
import functools
import types as _types

from numba import njit
from numba.core import codegen as _codegen
from numba.core import compiler as _compiler
from numba.core import config as _numba_config
from numba.core import typed_passes as _typed_passes
from numba.core.compiler_machinery import LoweringPass as _LoweringPass
from numba.core.compiler_machinery import register_pass as _register_pass
from numba.core.registry import CPUDispatcher as _CPUDispatcher


# -- the module passes of an inlined function's own library are deferred to its callers --
# numba compiles an inlined function into a library of its own and finalises it: it links
# in the callees' libraries and runs LLVM's module passes (a cheap and a full O3 pipeline)
# on the whole, then emits machine code. Every caller links that library in and runs the
# module passes again, on everything. Since every call of an inlined function from
# compiled code is inlined, and so optimised in the caller, the passes on its own library
# are work done twice over, at every level of the call tree. They are skipped there (and so
# for a callee, whose caller optimises the linked copy too): the library still gets numba's
# function passes, and the callers' module passes, with the callee inlined, are what make
# the fast code (docs/compile.md, measured). A Python twin (below) uses the same pipeline:
# it keeps its machine code, unoptimised at module level; Python's call overhead dominates.

_DEFER = "_cgym_defer_module_passes"


@_register_pass(mutates_CFG=False, analysis_only=True)
class _DeferModulePasses(_LoweringPass):
    """Before lowering: create the function's library (as numba's lowering would) and mark
    it, so that its finalisation skips the module passes, and, for a function compiled
    without its Python wrapper, the machine code."""

    _name = "cgym_defer_module_passes"

    def __init__(self):
        _LoweringPass.__init__(self)

    def run_pass(self, state):
        if state.library is None:
            state.library = state.targetctx.codegen().create_library(
                state.func_id.func_qualname)
            state.library.enable_object_caching()
        setattr(state.library, _DEFER, True)
        if state.flags.no_cpython_wrapper:
            setattr(state.library, _IR_ONLY, True)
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


# -- no machine code for a library that only compiled code uses --------------------------
# A function compiled without a Python wrapper (:func:`inlined`, :func:`callee`) is only
# ever called from compiled code, whose library links its LLVM IR into its own module. Its
# own machine code (which, since its module passes are skipped, holds every callee it links,
# unoptimised) would never run, so it is not emitted: the library is finalised as IR only,
# and numba's cache stores that IR (the kind "cgym-ir") instead of machine code plus IR.

_IR_ONLY = "_cgym_ir_only"
_IR_KIND = "cgym-ir"


def _finalize_final_module(self, _numba_finalize=_codegen.CPUCodeLibrary._finalize_final_module):
    if not getattr(self, _IR_ONLY, False):
        _numba_finalize(self)
        return
    self._finalize_dynamic_globals()
    self._verify_declare_only_symbols()
    self._finalized = True


def _serialize_using_object_code(
        self, _numba_serialize=_codegen.CPUCodeLibrary.serialize_using_object_code):
    if not getattr(self, _IR_ONLY, False):
        return _numba_serialize(self)
    return (self.name, _IR_KIND, self._get_module_for_linking().as_bitcode())


def _unserialize(cls, codegen, state,
                 _numba_unserialize=_codegen.CPUCodeLibrary._unserialize.__func__):
    name, kind, data = state
    if kind != _IR_KIND:
        return _numba_unserialize(cls, codegen, state)
    from llvmlite import binding as _ll

    self = codegen.create_library(name)
    self._final_module = self._shared_module = _ll.parse_bitcode(data)
    setattr(self, _DEFER, True)
    setattr(self, _IR_ONLY, True)
    self._finalized = True
    return self


def _get_executable(self, library, fndesc, env, _numba_get_executable=None):
    if not getattr(library, _IR_ONLY, False):
        return _numba_get_executable(self, library, fndesc, env)
    # No machine code, so no entry point and no environment global to set: the function
    # object numba keeps is never called (Python calls go to the twin).
    from numba import _dynfunc

    return _dynfunc.make_function(fndesc.lookup_module(), fndesc.qualname.split(".")[-1],
                                  f"compiled IR of {fndesc.qualname!r}", 0, env, (library,))


def _find_referenced_environments(self, _numba_find=None):
    # An IR-only library has no environment globals in the engine to set when it is
    # loaded from the cache (its callers have their own).
    if getattr(self.library, _IR_ONLY, False):
        return []
    return _numba_find(self)


def _load_overload(self, sig, target_context):
    """numba's ``Cache.load_overload`` without its refresh of the target context.

    numba refreshes the target context before every load from its cache. The first
    refresh imports and installs every lowering and typing registry of numba (its linear
    algebra imports SciPy to find BLAS): 0.5-1.5 s measured, most of a warm start
    (docs/compile.md), which a function loaded from the cache never uses: its machine
    code is linked already. Only the runtime that the loaded code may call into (NRT,
    what the refresh initialises first) is initialised here; the registries are loaded
    on the first compile (numba's compiler refreshes both contexts when it starts) or on
    the first look-up of a lowering, as before."""
    from numba.core.runtime import rtsys

    rtsys.initialize(target_context)
    with self._guard_against_spurious_io_errors():
        return self._load_overload(sig, target_context)


def install() -> None:
    """Replace numba's seven methods by the ones above, once per process (each replacement
    hands every library that is not marked as this module's to numba's own method)."""
    if getattr(_codegen.CPUCodeLibrary._optimize_final_module, "_cgym", False):
        return
    from numba.core import caching as _caching
    from numba.core import cpu as _cpu

    _caching.Cache.load_overload = _load_overload

    _compiler.CompileResult._find_referenced_environments = functools.partialmethod(
        _find_referenced_environments,
        _numba_find=_compiler.CompileResult._find_referenced_environments)

    _cpu.CPUContext.get_executable = functools.partialmethod(
        _get_executable, _numba_get_executable=_cpu.CPUContext.get_executable)
    _optimize_final_module._cgym = True
    _codegen.CPUCodeLibrary._optimize_final_module = _optimize_final_module
    _codegen.CPUCodeLibrary._finalize_final_module = _finalize_final_module
    _codegen.CPUCodeLibrary.serialize_using_object_code = _serialize_using_object_code
    _codegen.CPUCodeLibrary._unserialize = classmethod(_unserialize)


install()


# -- compiled code only: no wrappers, no machine code -------------------------------------
# numba gives every compiled function a CPython wrapper (it unboxes each argument: for a
# namedtuple of 40 arrays, a large function) and a C wrapper, lowers them, runs LLVM's
# function passes on them and emits their machine code, and every caller links them in
# again with the callee's library. An inlined function or a callee is called from compiled
# code only, where neither wrapper is used, so it is compiled without them, and without
# machine code (above). A call from Python goes to a twin: the same Python function under
# another qualified name, so that numba caches it apart, compiled with its wrapper when it
# is first called from Python.

class _CompiledCodeOnly(_CPUDispatcher):
    """The dispatcher of an :func:`sim.jit.inlined` function or a :func:`sim.jit.callee`:
    compiled code calls it (IR only, no wrappers); Python calls go to :meth:`python_twin`."""

    def python_twin(self):
        """The same function compiled with numba's Python wrapper (created on first use;
        cached on disk under ``<qualname>.python``)."""
        twin = self.__dict__.get("_python_twin")
        if twin is None:
            fn = self.py_func
            copy = _types.FunctionType(fn.__code__, fn.__globals__, fn.__name__,
                                       fn.__defaults__, fn.__closure__)
            copy.__qualname__ = f"{fn.__qualname__}.python"
            copy.__module__ = fn.__module__
            copy.__doc__ = fn.__doc__
            from numba.core.caching import NullCache

            twin = njit(cache=not isinstance(self._cache, NullCache), _nrt=False,
                        forceinline=False, pipeline_class=_InlinedCompiler)(copy)
            self.__dict__["_python_twin"] = twin
        return twin

    def __call__(self, *args, **kwargs):
        return self.python_twin()(*args, **kwargs)


def compiled_code_only(fn, forceinline: bool, cache: bool = True):
    """An :class:`_CompiledCodeOnly` dispatcher of ``fn`` (:func:`sim.jit.inlined` with
    ``forceinline``, :func:`sim.jit.callee` without)."""
    if _numba_config.DISABLE_JIT:
        return fn
    dispatcher = _CompiledCodeOnly(py_func=fn, locals={}, targetoptions=dict(
        nopython=True, _nrt=False, forceinline=forceinline, no_cpython_wrapper=True,
        no_cfunc_wrapper=True), pipeline_class=_InlinedCompiler)
    if cache:
        dispatcher.enable_caching()
    return dispatcher


def in_cache(dispatcher, sig) -> bool:
    """Whether numba's on-disk cache holds ``dispatcher`` for the argument types ``sig``
    (loaded into the dispatcher if so)."""
    if sig in dispatcher.overloads:
        return True
    cres = dispatcher._cache.load_overload(sig, dispatcher.targetctx)
    if cres is None:
        return False
    dispatcher.add_overload(cres)
    return True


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
