"""numba for the kernels: availability and the ``njit`` flavour every kernel uses (numba is imported, and the backend
switch and the thread settings live, in :mod:`estimators.kernels.runtime`)."""

from __future__ import annotations

import threading

from .cache import enable as _cache_enable
from .runtime import ENV_SWITCH, default_backend, num_threads, numba_import_error, numba_module, single_thread  # noqa: F401

__all__ = ["AVAILABLE", "ENV_SWITCH", "default_backend", "njit", "prange", "IMPORT_ERROR", "num_threads", "single_thread",
           "python_callable", "select", "pow2"]

_numba = numba_module()
AVAILABLE = _numba is not None
IMPORT_ERROR = numba_import_error()
prange = _numba.prange if AVAILABLE else range


#: mangled-name prefix of every function compiled from this package
_OURS = "_ZN10estimators"
_TUNING = threading.local()


def _tune_llvm() -> bool:
    """LLVM's loop unrolling off while numba optimises this package's kernels (and only theirs).

    The kernels' loops run over a handful of states, parameters or sigma points with sizes known only at run time;
    unrolled (with their remainder loops) they were 45 % of the LLVM code of the dual UKF's kernel and a quarter
    of its cold compile, for no measured speed (the point loops that matter are vectorised, not unrolled). numba
    has no per-function switch, so the two methods through which it optimises a library's code are wrapped: when
    the module holds a function of this package, the pipeline tuning options numba builds get
    ``loop_unrolling = False``. Other numba code in the process (a user's own kernels) is optimised as numba
    does. If numba's internals change, nothing is wrapped (False) and the kernels compile as before."""
    try:
        import llvmlite.binding as llvm
        from numba.core.codegen import CPUCodeLibrary
        orig_builder = llvm.create_pass_builder
        orig_functions = CPUCodeLibrary._optimize_functions
        orig_final = CPUCodeLibrary._optimize_final_module
    except (ImportError, AttributeError):  # pragma: no cover - another numba
        return False
    if getattr(CPUCodeLibrary, "_vehicle_estimation_tuning", False):
        return True

    def ours(module) -> bool:
        return any(f.name.startswith(_OURS) for f in module.functions)

    def create_pass_builder(tm, pto, *args, **kwargs):
        if getattr(_TUNING, "on", False):
            pto.loop_unrolling = False
        return orig_builder(tm, pto, *args, **kwargs)

    def _optimize_functions(self, ll_module):
        prev = getattr(_TUNING, "on", False)
        _TUNING.on = ours(ll_module)
        try:
            return orig_functions(self, ll_module)
        finally:
            _TUNING.on = prev

    def _optimize_final_module(self):
        prev = getattr(_TUNING, "on", False)
        _TUNING.on = ours(self._final_module)
        try:
            return orig_final(self)
        finally:
            _TUNING.on = prev

    llvm.create_pass_builder = create_pass_builder
    CPUCodeLibrary._optimize_functions = _optimize_functions
    CPUCodeLibrary._optimize_final_module = _optimize_final_module
    CPUCodeLibrary._vehicle_estimation_tuning = True
    return True


LLVM_TUNED = _tune_llvm() if _numba is not None else False


def njit(*args, parallel: bool = False, entry: bool = False, **kwargs):
    """``numba.njit`` with the project's settings: cached on disk (compiled once per set of sources, in the user's
    cache folder: :mod:`estimators.kernels.cache`), numpy's
    floating-point error model (a division by zero gives inf / nan, as in the numpy reference), no fastmath
    (results must equal the reference's to rounding).

    ``entry``: the function is called from Python (a kernel's entry point). Every other function is called only
    from compiled code and is built without numba's Python and C-callback wrappers: they are code that every
    compiled caller would link, optimise and cache again (functions that take or return the kernels' tuples of
    work arrays had wrappers larger than their bodies). :func:`python_callable` gives such a function a twin
    that Python can call (tests)."""
    if _numba is None:  # pragma: no cover
        raise ImportError("numba is not installed") from IMPORT_ERROR
    opts = dict(error_model="numpy", fastmath=False, parallel=parallel, nogil=True)
    if not entry:
        opts.update(no_cpython_wrapper=True, no_cfunc_wrapper=True)
    opts.update(kwargs)
    cached = opts.pop("cache", True)

    def decorate(fn):
        disp = _numba.njit(*(args if not (args and callable(args[0])) else ()), cache=False, **opts)(fn)
        if cached:      # in the user's cache folder (estimators.kernels.cache), not next to the source
            _cache_enable(disp)
        return disp

    if args and callable(args[0]):
        return decorate(args[0])
    return decorate


if _numba is not None:
    from numba.core import types as _types
    from numba.extending import intrinsic as _intrinsic

    @_intrinsic
    def select(typingctx, cond, a, b):
        """``a if cond else b`` of two floats without a branch (an LLVM ``select``): for branch-free kernels that LLVM
        vectorises, and cheap for numba to type (a conditional expression is three blocks of numba IR)."""
        if not isinstance(cond, _types.Boolean):
            return None
        sig = _types.float64(cond, _types.float64, _types.float64)      # numba casts the arguments to it

        def codegen(context, builder, signature, args):
            c, x, y = args
            return builder.select(c, x, y)

        return sig, codegen

    @_intrinsic
    def pow2(typingctx, kf):
        """``2 ** k`` of an integral float ``k`` in ``[-1022, 1023]``, from its bits (``(k + 1023) << 52``) without a
        conversion to an integer type (the magic-number trick: ``k + 1.5 * 2^52`` holds ``k`` in its low mantissa
        bits), so that a loop over it vectorises on any x86-64 (:func:`estimators.kernels.soa_math.exp`)."""
        if not isinstance(kf, _types.Float):
            return None
        sig = _types.float64(_types.float64)

        def codegen(context, builder, signature, args):
            from llvmlite import ir

            i64, f64 = ir.IntType(64), ir.DoubleType()
            t = builder.fadd(args[0], ir.Constant(f64, 6755399441055744.0))
            b = builder.bitcast(t, i64)
            b = builder.add(b, ir.Constant(i64, 1023))
            b = builder.shl(b, ir.Constant(i64, 52))
            return builder.bitcast(b, f64)

        return sig, codegen
else:  # pragma: no cover
    def select(cond, a, b):
        return a if cond else b

    def pow2(kf):
        return 2.0 ** kf


def python_callable(kernel):
    """A twin of the compiled-only function ``kernel`` (see :func:`njit`) that Python can call: the same Python
    function compiled with numba's wrappers, not cached (numba keys a cached function on its source, not on
    these options, so a cached twin and the original would read each other's entries)."""
    opts = dict(kernel.targetoptions)
    opts.pop("no_cpython_wrapper", None)
    opts.pop("no_cfunc_wrapper", None)
    opts.pop("nopython", None)
    opts["cache"] = False
    return _numba.njit(**opts)(kernel.py_func)
