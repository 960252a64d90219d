"""Python side of the compiled backend: packing a filter's belief and health into the kernels' layout,
the fused ``step`` and the offline ``filter`` over a whole recorded sequence.

A built-in estimator built with ``backend="numba"`` (the default when numba is installed and
``VEHICLE_ESTIMATION_NUMBA`` is not ``0``) keeps its belief, its random-walk variance, its run time and
its health bookkeeping packed in two arrays per batch (:mod:`estimators.kernels.layout`). One kernel call
does the whole :meth:`~estimators.core.base.Estimator.step` of every run (input checks, filter, outlier gate,
health, the estimate's arrays), in parallel over the runs for large batches. Where the numpy reference
would take a rare path (a covariance repair, a singular innovation covariance, non-finite numbers) or
raise (a bad input), the kernel stops and the step is done by the numpy reference on the unpacked
state, so results are those of the reference on every path. The reference attributes (``x``, ``P``,
``Pa``, ``health_monitor``, ...: a family's :attr:`CompiledMixin._synced`) stay readable: each is a
:class:`Synced` attribute, which unpacks the state on its first read after a compiled step.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from importlib import import_module
from typing import ClassVar

import numpy as np

from ..core.arguments import backend_arg
from ..core.health import Health
from ..core.types import Estimate, EstimateSequence, estimate_outputs
from . import layout as L
from ._nb import AVAILABLE, default_backend, num_threads
from .model import MC_LEN, model_config

#: batch size from which the kernels run in parallel over the runs (a parallel region costs more than a
#: whole filter step of a handful of runs)
PARALLEL_MIN_BATCH = 8


_POOL: list = [None, 0]     # the thread pool of the threaded parallel path and its size


def _forget_pool() -> None:    # a forked child has none of its parent's threads: it starts its own pool
    _POOL[0], _POOL[1] = None, 0


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_pool)


def _thread_pool(n: int) -> ThreadPoolExecutor:
    if _POOL[0] is None or _POOL[1] != n:
        if _POOL[0] is not None:
            _POOL[0].shutdown(wait=False)
        _POOL[0], _POOL[1] = ThreadPoolExecutor(max_workers=n, thread_name_prefix="vehicle-estimation"), n
    return _POOL[0]


def run_rows(rows, n: int, *args, parallel: bool = True) -> None:
    """``rows(i0, i1, *args)`` over the rows ``0 .. n - 1`` of a compiled kernel that releases the GIL: one chunk
    of rows per thread of the pool when ``parallel`` and numba may use more than one thread, else one call."""
    t = min(num_threads(), n) if parallel else 1
    if t <= 1:
        rows(0, n, *args)
        return
    futures = [_thread_pool(t).submit(rows, c * n // t, (c + 1) * n // t, *args) for c in range(t)]
    for f in futures:
        f.result()


def theta_outputs(phi: np.ndarray, Pphi: np.ndarray, log: np.ndarray | None = None):
    """``theta = exp(phi)``, ``theta_cov = diag(theta) Pphi diag(theta)`` of ``phi (..., k)``, ``Pphi (..., k, k)``,
    in place, with the arithmetic of :meth:`estimators.core.base.Estimator._make_estimate`: both backends report the
    same numbers for the same belief. ``log (k,)`` bool: the parameters in log space (``None``: all; the others, the
    signed offsets, are their ``phi``, :class:`estimators.core.params.ParamSpace`)."""
    if log is None:
        theta = np.exp(phi, out=phi)        # in place: the kernel's output arrays, (theta_i Pphi_ij) theta_j
        J = theta
    else:
        theta = np.where(log, np.exp(np.where(log, phi, 0.0)), phi)
        J = np.where(log, theta, 1.0)
    Pphi *= J[..., :, None]
    Pphi *= J[..., None, :]
    return theta, Pphi


def carray(a) -> np.ndarray:
    """``a`` as a C-contiguous, writeable array (a copy only where needed): the one array type a kernel is compiled
    for (a strided view or a read-only broadcast would each cost a compile of their own)."""
    a = np.asarray(a)
    return a if a.flags.c_contiguous and a.flags.writeable else np.array(a, order="C")


def resolve_backend(backend) -> str:
    if backend_arg(backend) is None:
        return default_backend()
    if backend == "numba" and not AVAILABLE:
        raise ValueError("backend='numba' needs numba (pip install numba); use backend='numpy'")
    return backend


#: the kernels' health output rows by name (``(T, NHF, B)`` float, ``(T, NHI, B)`` int, ``(T, NHB, B)`` bool;
#: :mod:`estimators.kernels.layout`)
HEALTH_ROWS = L.HF_FIELDS + L.HI_FIELDS + L.HB_FIELDS


def full_layout_note(model) -> str:
    """The one line an estimator of a model its kernels do not know (the full layout) says about its backend."""
    return (f"backend: numpy reference (this filter's compiled kernels know the classic parameter layout only, the "
            f"joint filters' the full one too; this {getattr(model, 'tyre', 'linear')}-tyre model has the full layout)")


class Synced:
    """A reference attribute of a compiled estimator (``x``, ``P``, ``health_monitor``, ...): while the packed
    state is the truth (after a compiled step) the first read unpacks it (:meth:`CompiledMixin._unpack`); a
    write sets the attribute."""

    __slots__ = ("name", "slot")

    def __init__(self, name: str) -> None:
        self.name, self.slot = name, "_synced_" + name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        d = obj.__dict__
        if d.get("_stale"):
            obj._unpack()
        try:
            return d[self.slot]
        except KeyError:
            raise AttributeError(f"{type(obj).__name__!r} object has no attribute {self.name!r}") from None

    def __set__(self, obj, value) -> None:
        obj.__dict__[self.slot] = value


class CompiledMixin:
    """Compiled ``step`` / ``filter`` for a built-in estimator (see the module docstring).

    Subclasses name their kernel (``compiled_kernels[0]``, ``"module:function"``), list the reference attributes
    the packed state holds (``_synced``: each becomes a :class:`Synced` attribute) and define the hooks
    ``_bel_pack`` / ``_bel_unpack`` / ``_kernel_options``.
    """

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        for name in cls.__dict__.get("_synced", ()):
            setattr(cls, name, Synced(name))

    #: attribute names that live in the packed state while it is the truth
    _synced: ClassVar[tuple[str, ...]] = ()
    #: the filter's kernel first, ``"module:function"`` (imported on first use, so that a run compiles only the kernel
    #: of the filter it uses): ``rows(b0, b1, T, us, zs, ...)``, see :meth:`_rows_kernel`
    compiled_kernels: ClassVar[tuple[str, ...]] = ()
    #: largest batch the kernel is used for (``None``: any); above it the numpy reference is faster
    _compiled_max_batch: ClassVar[int | None] = None
    #: the same when the kernels run on one thread (``numba.set_num_threads(1)``, a sweep's pool worker, a
    #: one-core machine): the per-run kernel against numpy's batched array operations on one core
    _single_thread_max_batch: ClassVar[int | None] = None
    #: the filter's kernel across runs (``"module:function"``, the arguments of ``compiled_kernels[0]``: the runs of
    #: a chunk side by side in the innermost loops, :mod:`estimators.kernels.soa_common`) and the batch size from
    #: which it replaces the per-run kernel (then ``_single_thread_max_batch`` does not apply)
    _soa_kernel: ClassVar[str | None] = None
    _soa_min_batch: ClassVar[int] = 64

    # ------------------------------------------------------------------ set-up
    def _init_backend(self, backend) -> None:
        self.backend = resolve_backend(backend)
        self.backend_note = None
        if self.backend == "numba" and not self._compiled_supported():
            self.backend, self.backend_note = "numpy", full_layout_note(self.model)
        limits = [self._compiled_max_batch]
        if self._single_thread_max_batch is not None and num_threads() <= 1 and not self._use_soa():
            limits.append(self._single_thread_max_batch)
        self._fast = self.backend == "numba" and self._compiled_supported() and all(
            n is None or self.B <= n for n in limits)
        self._packed = None
        self._stale = False
        self._g = None
        self._rows = None

    def _use_soa(self) -> bool:
        return self._soa_kernel is not None and self.B >= self._soa_min_batch

    def _compiled_supported(self) -> bool:
        # the classic kernels know the classic parameter layout only (linear tyres, no offsets): a full-layout model
        # (Magic-Formula tyres, mu, sensor offsets) runs the numpy reference unless the filter has a full-layout kernel
        # (the joint filters: estimators.filters.joint.filters._CompiledJoint)
        return self.model.name in ("kinematic", "four-wheel") and getattr(self.model, "layout", "classic") == "classic"

    def _build_g(self, hm) -> np.ndarray:
        m = self.model
        nx, nz, k, nth = m.nx, m.nz, self.k, m.ntheta
        head = np.zeros(L.G_HEADER)
        head[[L.G_NX, L.G_NZ, L.G_K, L.G_NTH, L.G_NU]] = nx, nz, k, nth, m.nu
        head[L.G_GAMMA], head[L.G_W] = self.gamma, hm.window
        head[L.G_DIVW], head[L.G_MAXREJ] = hm.diverge_windows, hm.max_rejections
        head[L.G_NREQ] = len(self.requested)     # the considered parameters do not count for the switch-off
        head[L.G_WLAGS], head[L.G_WHIGH], head[L.G_WW] = hm.lags, hm.white_high, hm.white_window
        if self.switch_off is not None:
            head[L.G_SWON], head[L.G_SWREL], head[L.G_SWHOLD] = 1.0, self.switch_off.rel_std, self.switch_off.hold
        sections = [("mc", model_config(m)), ("idx", self._est_idx.astype(float))]
        sections += self._kernel_options(head)
        sections += list(zip(("low", "high", "gate"), hm.tables))
        offs = {"mc": L.G_OFF_MC, "idx": L.G_OFF_IDX, "wm": L.G_OFF_WM, "wc": L.G_OFF_WC, "wm2": L.G_OFF_WM2,
                "wc2": L.G_OFF_WC2, "low": L.G_OFF_LOW, "high": L.G_OFF_HIGH, "gate": L.G_OFF_GATE}
        parts, pos = [head], L.G_HEADER
        for name, arr in sections:
            head[offs[name]] = pos
            parts.append(np.asarray(arr, dtype=float).ravel())
            pos += parts[-1].size
        assert len(parts[1]) == MC_LEN
        return np.ascontiguousarray(np.concatenate(parts))

    # ------------------------------------------------------------------ packing
    def _pack(self) -> None:
        """Reference attributes -> packed state (after a reset or a reference step)."""
        hm = self.health_monitor
        self._hm = hm
        B = self.B
        if self._g is None:
            self._g = self._build_g(hm)
        bel = self._bel_pack()
        # the layout's dynamic part (kernels.layout): [qp | t_run | the monitor's float state], its int state
        hm_f, dyn_i = hm.state_arrays()
        dyn_f = np.concatenate([self._qp, np.broadcast_to(self._t_run, (B,))[:, None], hm_f], axis=1)
        self._packed = (np.ascontiguousarray(np.concatenate([bel, dyn_f], axis=1)), np.ascontiguousarray(dyn_i))
        self._pos = hm.position
        self._lb = bel.shape[1]
        self._cst = np.ascontiguousarray(np.concatenate(
            [self.Q.reshape(B, -1), self.R.reshape(B, -1), self._theta_known] + self._cst_extra(), axis=1))
        self._st = np.zeros((B, 3), dtype=np.int64)

    def _cst_extra(self) -> list:
        return [self._phi_lo, self._phi_hi]

    def _unpack(self) -> None:
        """Packed state -> reference attributes (views of the belief, copies of the health bookkeeping)."""
        self._stale = False
        sf, si = self._packed
        k = self.k
        lb = self._lb
        self._bel_unpack(sf[:, :lb])
        df = sf[:, lb:]
        self._qp = df[:, :k]
        self._t_run = df[:, k + L.DF_TRUN].copy()
        hm = self._hm
        hm.load_state_arrays(df[:, k + L.DF_NISSUM:], si, self._pos)
        self.health_monitor = hm
        # the attributes may now be changed by reference code: pack again before the next compiled step
        self._packed = None

    def reset(self, *args, **kwargs):
        if self._stale:
            self._unpack()
        self._packed = None
        return super().reset(*args, **kwargs)

    def filter(self, u, z):
        if not self._fast:
            return super().filter(u, z)
        u, z = self._parse_sequence(u, z)
        return self._flag_absurd_sequence(self._fast_filter(u, z), u)

    # ------------------------------------------------------------------ the compiled step
    def _run_kernel(self, us, zs):
        """One kernel call over ``us (T, B, nu)``, ``zs (T, B, nz)``; returns ``(steps done by every run, new state,
        outputs)``."""
        if self._packed is None:
            self._pack()
        sf, si = self._packed
        T, B = us.shape[0], self.B
        m = self.model
        nx, k = m.nx, self.k
        xo = np.empty((T, B, nx))
        Po = np.empty((T, B, nx, nx))
        tho = np.empty((T, B, k))
        thco = np.empty((T, B, k, k))
        hfo = np.empty((T, L.NHF, B))
        hio = np.empty((T, L.NHI, B), dtype=np.int64)
        hbo = np.empty((T, L.NHB, B), dtype=np.bool_)
        sf2 = np.empty_like(sf)
        si2 = np.empty_like(si)
        st = self._st
        rows = self._rows
        if rows is None:
            rows = self._rows = self._rows_kernel()
        run_rows(rows, B, T, us, zs, sf, sf2, si, si2, self._cst, self._g, self._pos, xo, Po, tho, thco, hfo, hio, hbo,
                 st, parallel=B >= PARALLEL_MIN_BATCH)
        done = int(st[0, 0]) if B == 1 else int(st[:, 0].min())
        if done > 0:    # the steps every run did (beyond them the outputs are not used)
            space = getattr(self, "space", None)
            tho, thco = theta_outputs(tho[:done], thco[:done], None if space is None or space.all_log else space.log)
        return done, (sf2, si2), (xo, Po, tho, thco, hfo, hio, hbo)

    def _rows_kernel(self):
        """The filter's kernel (``compiled_kernels[0]``) over the runs ``b0 .. b1 - 1``: ``rows(b0, b1, T, us, zs, ...)`` with the
        GIL released, run on chunks of runs in Python threads from ``PARALLEL_MIN_BATCH`` runs (:func:`run_rows`). One
        compiled entry point per filter: a ``parallel=True`` variant beside it would cost its own cold compile of the
        whole kernel, and numba's parallel launch cost about a millisecond per call at B = 1024 (measured with
        the joint UKF's former ``prange`` kernel: 4.45 ms per step called one step at a time against 3.33 ms per
        step within one call)."""
        module, _, name = (self._soa_kernel if self._use_soa() else self.compiled_kernels[0]).partition(":")
        return getattr(import_module(module), name)

    def _fast_step(self, u, z):
        if self._estimate is None:
            raise RuntimeError(f"{type(self).__name__}.step() called before reset()")
        u = self._parse_step_input(u, self._u_shape, "u")
        z = self._parse_step_input(z, self._z_shape, "z")
        if not (u.flags.c_contiguous and u.flags.writeable):
            u = np.array(u)
        if not (z.flags.c_contiguous and z.flags.writeable):
            z = np.array(z)
        done, state, outs = self._run_kernel(u[None], z[None])
        if done < 1:            # a rare path or a bad input: the numpy reference does (or refuses) this step
            return self._reference_step(u, z)
        self._commit(state, 1)
        self.t += self.model.dt
        self._estimate = self._estimate_from(outs, 0, self.t)
        return self._estimate

    def _commit(self, state, steps: int) -> None:
        self._packed = state
        self._pos = (self._pos + steps) % self._hm.window
        self._stale = True          # the reference attributes are unpacked on their next read

    def _reference_step(self, u, z):
        if self._stale:
            self._unpack()
        self._packed = None
        return super()._reference_step(u, z)

    def _estimate_from(self, outs, i, t):
        xo, Po, tho, thco, hfo, hio, hbo = outs
        h = Health.from_rows(HEALTH_ROWS, (*hfo[i], *hio[i], *hbo[i]), self._hm.window)
        return Estimate(t, xo[i], Po[i], tho[i], thco[i], self.param_names, self.model.state_names, h)

    # ------------------------------------------------------------------ offline
    def _fast_filter(self, u, z):
        """Whole sequence in as few kernel calls as possible; a step the kernel cannot do goes to the reference."""
        T = u.shape[0]
        dt = self.model.dt
        chunks = []
        i = 0
        while i < T:
            us, zs = u[i:], z[i:]
            done, state, outs = self._run_kernel(us, zs)
            if 0 < done < us.shape[0] and self.B > 1 and (self._st[:, 0] > done).any():
                # some run stopped early: redo the steps every run completed, so that the state is that of step done
                done2, state, outs = self._run_kernel(np.ascontiguousarray(us[:done]), np.ascontiguousarray(zs[:done]))
                assert done2 == done
            if done > 0:
                self._commit(state, done)
                t = self.t
                ts = np.empty(done)
                for j in range(done):
                    t += dt
                    ts[j] = t
                self.t = t
                chunks.append((ts, tuple(o[:done] for o in outs)))
                self._estimate = self._estimate_from(outs, done - 1, self.t)
                i += done
            if i < T:
                e = self._reference_step(u[i], z[i])
                chunks.append((np.array([e.t]), estimate_outputs(e)))
                i += 1
        return EstimateSequence.from_chunks(chunks, self.param_names, self.model.state_names, self.nis_window)

