"""Compiled functions that the hot loop calls through a pointer, so that no caller compiles
them.

numba links the machine code of every compiled callee into each caller and optimises it
again there. A big function that a step rarely runs (Lemke's method, Murty's pivoting and
the enumeration behind the closed-form LCP of sizes 1 and 2) therefore costs compile time
in every entry point that steps the simulator: ``Simulator.step``, the closed loop of
``run_scenario``, the environment's step, the vector env's kernels (measured: about 20 s
of CPU, a quarter of a cold first env step; docs/compile.md).

A :class:`PointerEntry` is such a function compiled once as a C function (numba
``cfunc``, cached on disk), whose address the process keeps in a global cell that LLVM
knows by name. Compiled callers call it with :meth:`PointerEntry.caller`'s intrinsic:
their machine code holds a load of the cell and an indirect call, and stays cacheable
(the name is resolved when cached code is loaded). :meth:`PointerEntry.load` compiles (or
loads from the cache) the C function and publishes its address; the simulator loads its
entries when it builds its first system (:func:`sim.simulator._fill`). A cell still 0
makes the call return the entry's ``unavailable`` status instead of jumping anywhere.

Arguments cross the C boundary flattened: an integer (or a boolean) as an ``int64``, a float as a
``float64``, a C-contiguous array as its data pointer followed by its dimensions
(``int64`` each). The C function rebuilds array views with :func:`pointer_view`.
"""

from __future__ import annotations

import ctypes
import heapq
import json
import os
import subprocess
import sys
import threading
import weakref

import llvmlite.binding as llvm
from llvmlite import ir
from numba import cfunc, types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["PointerEntry", "pointer_view", "pointer_at", "flat_signature",
           "BackgroundCompile"]


def flat_signature(*args) -> types.Signature:
    """The C signature (returning int64) of an entry whose compiled callers pass ``args``:
    ``"i8"`` (an integer), ``"f8"`` (a float), or ``(dtype, ndim)`` for a C-contiguous
    array, e.g. ``(types.float64, 2)`` (flattened to the pointer and ``ndim`` int64)."""
    flat = []
    for a in args:
        if a == "i8":
            flat.append(types.int64)
        elif a == "f8":
            flat.append(types.float64)
        else:
            dtype, ndim = a
            flat.append(types.CPointer(dtype))
            flat += [types.int64] * int(ndim)
    return types.int64(*flat)


@intrinsic
def pointer_view(typingctx, ptr, shape):
    """A C-contiguous array view with ``shape`` (a tuple of ints) over the data pointer
    ``ptr``, with no reference count (usable in ``_nrt=False`` code); valid while the
    memory behind the pointer lives (the call that passed it)."""
    if not isinstance(ptr, types.CPointer) or not isinstance(shape, types.BaseTuple):
        return None
    sig = types.Array(ptr.dtype, len(shape), "C")(ptr, shape)

    def codegen(context, builder, signature, args):
        from sim.layout import _view_of  # sim.layout imports the kernels that use this

        return _view_of(context, builder, ptr.dtype, len(shape), args[0], args[1],
                        signature.args[1])

    return sig, codegen


@intrinsic
def pointer_at(typingctx, address, like):
    """The data pointer at ``address`` (an integer), typed as a pointer to the dtype of the
    array ``like`` (a marker only: its data is not used). For arrays whose addresses are
    passed in an int64 array, e.g. the trace of :mod:`controllers.entries`."""
    if not isinstance(address, types.Integer) or not isinstance(like, types.Array):
        return None
    sig = types.CPointer(like.dtype)(address, like)

    def codegen(context, builder, signature, args):
        ptr_type = context.get_data_type(like.dtype).as_pointer()
        return builder.inttoptr(args[0], ptr_type)

    return sig, codegen


def _warn_probe_unavailable(exc: Exception) -> None:
    """Say once that the cache probe of :meth:`PointerEntry.is_cached` is unavailable."""
    global _PROBE_WARNED
    if not _PROBE_WARNED:
        import warnings

        warnings.warn(f"complementarity-gym: this numba's private CFunc API differs "
                      f"({type(exc).__name__}: {exc}); compiled entries are compiled or "
                      f"loaded through numba's public API instead (correct, maybe slower "
                      f"to start).", RuntimeWarning, stacklevel=3)
        _PROBE_WARNED = True


_PROBE_WARNED = False


class PointerEntry:
    """A compiled C function called by address from compiled code (module docstring).

    ``symbol``: the process-global name of the cell that holds the address (versioned:
    change it when the signature changes); ``signature``: :func:`flat_signature` of the
    arguments; ``function``: the Python function to compile as the C function (it
    receives the flattened arguments), or its ``"module:name"`` (imported when the entry
    is loaded: for a body that needs a module which imports the caller's);
    ``unavailable``: the status a call returns while
    the entry is not loaded; ``options``: numba options of the C function (e.g.
    ``{"_nrt": False}``, as :mod:`sim.jit`'s kinds, for a body that must not inherit the
    reference-counting runtime).
    """

    def __init__(self, symbol: str, signature: types.Signature, function,
                 unavailable: int, options: dict | None = None):
        self.symbol = symbol
        self.signature = signature
        self._function = function
        self.unavailable = int(unavailable)
        self.options = dict(options or {})
        self._cell = ctypes.c_int64(0)
        llvm.add_symbol(symbol, ctypes.addressof(self._cell))
        self._compiled = None
        self.caller = self._make_caller()

    @property
    def function(self):
        """The Python function compiled as the C function."""
        if isinstance(self._function, str):
            import importlib

            module, name = self._function.split(":")
            self._function = getattr(importlib.import_module(module), name)
        return self._function

    @property
    def loaded(self) -> bool:
        return self._cell.value != 0

    @property
    def compiled_here(self) -> bool | None:
        """Whether this process compiled the C function (a cold cache) rather than loading
        it from numba's cache; ``None`` before :meth:`load`."""
        if self._compiled is None:
            return None
        return self._compiled.cache_hits == 0

    def is_cached(self) -> bool:
        """Whether numba's on-disk cache holds this C function; if it does, the entry is
        loaded from it now (the probe is the load: milliseconds, and no second read of
        the cache). Loaded already: True."""
        if self._compiled is not None:
            return True
        try:
            probe = self._probe_cache()
        except (ImportError, AttributeError, TypeError) as exc:
            # numba's private API moved (the probe reads CFunc's internals, as sim/jit.py's
            # patches do): report "not cached", and load() compiles through the public API
            _warn_probe_unavailable(exc)
            return False
        if probe is None:
            return False
        self._compiled = probe
        self._cell.value = probe.address
        return True

    def _probe_cache(self):
        """numba's cached CFunc of this entry, loaded (None: not in the cache). Reads
        numba's private CFunc state (tested on numba 0.60-0.68.1)."""
        from numba.core import sigutils
        from numba.core.ccallback import CFunc
        from numba.core.compiler_lock import global_compiler_lock

        probe = CFunc(self.function, sigutils.normalize_signature(self.signature), {},
                      dict(self.options))
        probe.enable_caching()
        with global_compiler_lock:
            cres = probe._cache.load_overload(probe._sig, probe._targetdescr.target_context)
            if cres is None:
                return None
            # the rest of CFunc.compile() on a cache hit
            probe._cache_hits += 1
            probe._library = cres.library
            probe._wrapper_name = cres.fndesc.llvm_cfunc_wrapper_name
            probe._wrapper_address = probe._library.get_pointer_to_function(
                probe._wrapper_name)
        return probe

    def load(self) -> int:
        """Compile (or load from numba's cache) the C function and publish its address to
        the compiled code of this process; returns the address. Idempotent."""
        if self._compiled is None:
            compiled = cfunc(self.signature, cache=True, **self.options)(self.function)
            self._compiled = compiled            # keeps the machine code alive
            self._cell.value = compiled.address
        return self._cell.value

    def _make_caller(self):
        symbol, unavailable = self.symbol, self.unavailable
        expected = self.signature.args

        @intrinsic
        def call(typingctx, *args):
            flat = []
            for a in args:
                if isinstance(a, types.Array):
                    if a.layout != "C":
                        return None
                    flat.append(types.CPointer(a.dtype))
                    flat += [types.int64] * a.ndim
                elif isinstance(a, (types.Integer, types.Boolean)):
                    flat.append(types.int64)
                elif isinstance(a, types.Float):
                    flat.append(types.float64)
                else:
                    return None
            if tuple(flat) != tuple(expected):
                raise TypeError(f"{symbol}: the arguments {args} flatten to {flat}, but the "
                                f"entry's C signature takes {list(expected)}.")
            # the arguments reach the lowering as one star-argument tuple
            sig = types.int64(types.StarArgTuple.from_types(args))

            def codegen(context, builder, signature, llargs):
                i64 = ir.IntType(64)
                values = []
                packed = llargs[0]
                for k, ty in enumerate(signature.args[0].types):
                    v = builder.extract_value(packed, k)
                    if isinstance(ty, types.Array):
                        ary = context.make_array(ty)(context, builder, v)
                        values.append(ary.data)
                        for d in range(ty.ndim):
                            values.append(context.cast(builder,
                                                       builder.extract_value(ary.shape, d),
                                                       types.intp, types.int64))
                    elif isinstance(ty, (types.Integer, types.Boolean)):
                        values.append(context.cast(builder, v, ty, types.int64))
                    else:
                        values.append(context.cast(builder, v, ty, types.float64))
                fnty = ir.FunctionType(i64, [x.type for x in values])
                cell = builder.module.globals.get(symbol)
                if cell is None:
                    cell = ir.GlobalVariable(builder.module, i64, name=symbol)
                    cell.linkage = "external"
                address = builder.load(cell)
                result = cgutils.alloca_once_value(builder, ir.Constant(i64, unavailable))
                with builder.if_then(builder.icmp_unsigned("!=", address,
                                                           ir.Constant(i64, 0)),
                                     likely=True):
                    entry = builder.inttoptr(address, fnty.as_pointer())
                    builder.store(builder.call(entry, values), result)
                return builder.load(result)

            return sig, codegen

        call.__name__ = f"call_{symbol}"
        return call


class BackgroundCompile:
    """A job for this process's background compiler: a child process that compiles into
    numba's on-disk cache while this process compiles something else (on a cold cache with
    two cores, its compile seconds then come off the wall time; docs/compile.md).

    ``target``: ``"module:function"``, a function that compiles what is wanted (the child
    calls it with the literal ``args``). One child runs the jobs one at a time, lowest
    ``priority`` first (then in the order they were started), so that they do not share
    the second core with each other and the job needed first is done first. :meth:`wait`
    waits for this job, after which the caller's load is a cache hit (or compiles
    in-process, if the job failed). ``CGYM_BACKGROUND_COMPILE=0`` turns this off
    (:meth:`start` then returns ``None``).
    """

    def __init__(self, target: str, args: tuple = (), priority: int = 10):
        self.target = target
        self.args = tuple(args)
        self.priority = int(priority)
        self._forget()
        _JOBS.add(self)

    def _forget(self) -> None:
        """Not started (also in a forked child, where the parent's child and feeding thread
        do not exist: a job the parent had queued would never finish there)."""
        self.started = False
        self.ok: bool | None = None          # None until done; False: the job failed
        self.error: str | None = None        # why it failed (the child's exception)
        self._told = False
        self._done = threading.Event()

    @staticmethod
    def enabled() -> bool:
        return os.environ.get("CGYM_BACKGROUND_COMPILE", "1") != "0"

    @property
    def running(self) -> bool:
        """Started and not finished."""
        return self.started and not self._done.is_set()

    def start(self) -> BackgroundCompile | None:
        """Queue the job (once); ``None`` if background compiles are off."""
        if not self.enabled():
            return None
        if not self.started:
            self.started = True
            _compiler().submit(self)
        return self

    def _finish(self, ok: bool) -> None:
        self.ok = ok
        self._done.set()

    def wait(self, what: str = "", timeout: float = 900.0) -> bool | None:
        """Wait for the job (if it was started): whether it succeeded, or ``None``. A wait
        of more than 2 s says on stderr that ``what`` is compiling (:class:`sim.jit.
        compile_notice`)."""
        if not self.started:
            return None
        from sim.jit import compile_notice

        with compile_notice(self, f"{what or self.target} (in a background process)"):
            if not self._done.wait(timeout):
                self.error = f"no answer within {timeout:g} s"
        if not self.ok and os.environ.get("CGYM_QUIET_COMPILE") != "1" and not self._told:
            self._told = True
            sys.stderr.write(f"complementarity-gym: the background compile of "
                             f"{what or self.target} failed ({self.error}); this process "
                             f"compiles it instead.\n")
        return self.ok

    @property
    def loaded(self) -> bool:
        """For :class:`sim.jit.compile_notice`: the job has finished."""
        return self._done.is_set()


class _Compiler:
    """The child process of :class:`BackgroundCompile` and the thread that feeds it: one
    job at a time, one JSON line each way (``[module, function, args]`` in, ``{"ok": ...}``
    out). When the queue is empty the child exits (its stdin is closed); a later job starts
    a new one."""

    def __init__(self):
        self._lock = threading.Condition()
        self._queue: list = []
        self._seq = 0
        self._thread: threading.Thread | None = None

    def submit(self, job: BackgroundCompile) -> None:
        with self._lock:
            self._seq += 1
            heapq.heappush(self._queue, (job.priority, self._seq, job))
            self._lock.notify()
            if self._thread is None:
                self._thread = threading.Thread(target=self._feed, name="cgym-compile",
                                                daemon=True)
                self._thread.start()

    def _spawn(self) -> subprocess.Popen:
        root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
        env = dict(os.environ)
        env["CGYM_BACKGROUND_COMPILE"] = "0"          # the child starts no child
        env["PYTHONPATH"] = os.pathsep.join([root] + [p for p in
                                                      [env.get("PYTHONPATH")] if p])
        return subprocess.Popen([sys.executable, "-c", "import sim.entries as e; e._serve()"],
                                env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                stderr=subprocess.DEVNULL, text=True, bufsize=1)

    def _feed(self) -> None:
        child = None
        while True:
            with self._lock:
                while not self._queue:
                    self._lock.wait()
                _, _, job = heapq.heappop(self._queue)
            ok = False
            try:
                if child is None or child.poll() is not None:
                    child = self._spawn()
                module, function = job.target.split(":")
                child.stdin.write(json.dumps([module, function, list(job.args)]) + "\n")
                child.stdin.flush()
                line = child.stdout.readline()
                answer = json.loads(line) if line else {"error": "the child process died"}
                ok = bool(answer.get("ok"))
                job.error = answer.get("error")
            except (OSError, ValueError) as exc:
                job.error = f"{type(exc).__name__}: {exc}"
                child = None
            with self._lock:
                idle = not self._queue
            if idle and child is not None:       # no job left: let the child exit (and
                child.stdin.close()              # reap it, so that its CPU seconds count
                child.wait()                     # in RUSAGE_CHILDREN)
                child = None
            job._finish(ok)


_COMPILER: list = []
_JOBS: weakref.WeakSet = weakref.WeakSet()


def _after_fork_in_child() -> None:
    _COMPILER.clear()
    for job in list(_JOBS):
        if job.running:
            job._forget()


os.register_at_fork(after_in_child=_after_fork_in_child)


def _compiler() -> _Compiler:
    if not _COMPILER:
        _COMPILER.append(_Compiler())
    return _COMPILER[0]


def _serve() -> None:
    """The background compiler's child: run each job read from stdin, answer on stdout."""
    import importlib

    answers, sys.stdout = sys.stdout, sys.stderr     # nothing else writes to the pipe
    for line in sys.stdin:
        try:
            module, function, args = json.loads(line)
            getattr(importlib.import_module(module), function)(*args)
            answer = {"ok": True}
        except Exception as exc:  # the parent compiles in-process instead
            answer = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
        answers.write(json.dumps(answer) + "\n")
        answers.flush()
