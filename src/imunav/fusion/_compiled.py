"""How the fusion's compiled code is declared: the options of its kernels and helpers.

The kernels the package calls from Python (``filter_run``, ``_strapdown_kernel``, ``rts``,
``smoothed_trajectory``, ``mount_matrix``) are declared with :func:`imunav._jit.kernel`
(one signature, disk cache, compiled ahead by a first run's helper). The functions they
call are :func:`helper`: compiled when their caller is. Most are not cached on their own:
numba's cache of a kernel holds the machine code of everything it calls (a warm run loads
the kernel without compiling a helper), so a helper's own entry is read only when another
process compiled it first. That is what the ones declared with their signature are for
(session 7, :data:`STAGE_AHEAD`): ``filter_run``'s measurement, transition and injection
helpers, which a first run's forked fusion stage compiles while the helper process
compiles the strapdown and the filter, whose compile then loads them (9.2 -> 5.3 CPU s
for the filter itself with those cached; the empty-cache demo 10.3-11.6 -> 9.9-10.5 s in
alternating runs).

What a first run's compile costs, and why the code is written the way it is (measured with
an empty ``NUMBA_CACHE_DIR``; ``benchmarks/bench_fusion.py --compile``):

* where it goes (session 6: the five kernels in one fresh process, 13-15.5 CPU s on the
  shared 2-core machine, load 2-4; numba 0.68): numba's lowering to LLVM IR (Python)
  5.5 s, LLVM 5.6 s (machine code 1.9, module passes 1.6, function passes 1.3), type
  inference proper 1.6 s, numba's other passes (SSA, rewrites, bytecode) 2.5 s. The
  10 s of ``nopython_type_inference`` that ``filter_run``'s ``pipeline_times`` shows are
  mostly its helpers' whole compiles, which run nested in its typing;
* so the cost follows the amount of lowered code (13k numba IR instructions, 87k lines of
  LLVM IR for the five kernels; ``filter_run``'s own function 20k): each helper's library
  is optimised and turned into machine code on its own, then again inside every kernel
  that links it. Per construct, numba's lowering alone: a ``range`` loop 5-6 ms, a call of
  a helper 6 ms, a slice 4 ms, a constant index ``a[0]`` 2 ms (numba tries a
  ``static_getitem`` lowering first and fails), a float multiply 0.5 ms;
* every ``njit`` function also gets a Python wrapper (unboxing each argument) and a C
  wrapper: 11 % of the lowered LLVM here (98.7k -> 87.5k lines without them), so the
  helpers have neither and the kernels no C wrapper (:class:`_Helper`);
* small helpers cost 0.1-0.4 s each, and inlining them at numba's IR level
  (``inline="always"``) made ``filter_run`` cost more (30 s instead of 14 s in session 5:
  every call site is typed again; session 6, only the helpers with one call site:
  still slower, 21-22 s against 15-18 s);
* a slice assignment (``a[:, :] = b``, ``a[i] = b``) compiles numba's shape-mismatch error
  path with its message formatting: about 5 CPU s per call site. The kernels copy with
  loops or swap references instead;
* ``np.linalg.solve`` and ``@`` on small matrices bind LAPACK/BLAS (seconds of compile);
  the kernels use loops, and the smoother one Cholesky routine (a second, LU solver as
  its fallback cost 0.5 s for a case the drives never reach: a diagonal load instead);
* statements that differ only in their indices are one loop over a small table
  (``ekf._PHI_BLOCKS``), as numba compiles each statement on its own;
* ``_dbg_optnone`` on the per-epoch helpers (no LLVM optimisation, no inlining) saves
  compile time but makes ``filter_run`` uncacheable ("dynamic globals"): not used;
* ``error_model="numpy"``: a division does not compile a ``ZeroDivisionError`` branch
  (the kernels guard their divisions; a zero gives inf/NaN, which the plausibility checks
  of the results report).
"""

from __future__ import annotations

import functools

from numba import njit, types

__all__ = ["FASTMATH", "OPTIONS", "F8_3D", "KERNEL_MODULES", "STAGE_AHEAD", "helper",
           "compile_helpers_ahead"]

FASTMATH = frozenset({"nsz", "arcp", "contract", "afn", "reassoc"})
"""LLVM fast-math flags of every fusion kernel (no ``nnan``/``ninf``: NaN checks stay)."""
OPTIONS = {"fastmath": set(FASTMATH), "error_model": "numpy", "no_cfunc_wrapper": True}
"""numba options of every fusion kernel and helper (no C-callable wrapper: nothing takes
their address; a kernel keeps its Python wrapper, a helper has none, see :func:`helper`)."""


KERNEL_MODULES = ("imunav.stationary", "imunav.gpsvel", "imunav.fusion")
"""The modules whose kernels :func:`imunav.fusion.fuse` and the outage test call, in the
order they reach them (stops, GPS latency, then the fusion's own): ``imunav fuse`` runs in
:func:`imunav._jit.compile_ahead` of them, as ``imunav analyze`` does of its own plan."""
F8_3D = types.Array(types.float64, 3, "C")
"""A C-contiguous float64 array of 3 dimensions (the per-epoch covariances)."""


class _Helper:
    """A compiled helper (:func:`helper`): the kernels call :attr:`compiled`, compiled
    without numba's Python wrapper (the boxing and unboxing of every argument, about
    10 % of the fusion's compile, and the helpers are never called from Python in a
    run); a call from Python (the tests' oracles) goes to a second dispatcher of the
    same function with the wrapper, compiled on its first call.

    A helper given its signature (``argtypes``) is cached on disk too, and another process
    can compile it ahead (:func:`compile_helpers_ahead`): ``filter_run``'s compile, which
    compiles every helper it calls while it types them, then loads it instead (its own
    compile 9.2 -> 5.3 CPU s with the measurement and transition helpers cached, session
    7). In a first run (a compile-ahead helper process running) its compile takes the
    same per-kernel ``flock`` as the kernels (:mod:`imunav._jit`): a process that needs
    it while another compiles it waits and loads it."""

    def __init__(self, fn, argtypes: tuple = ()):
        functools.update_wrapper(self, fn)
        self.py_func = fn
        self.argtypes = tuple(argtypes)
        self.name = f"{fn.__module__}.{fn.__qualname__}"
        self.compiled = njit(no_cpython_wrapper=True, cache=bool(argtypes), **OPTIONS)(fn)
        self._python = None
        if argtypes:
            from .._jit import locked_compile

            self.compiled.compile = locked_compile(self.name, self.compiled.compile)
            _AHEAD.append(self)

    @property
    def _numba_type_(self):
        # what numba's typeof sees when a kernel refers to the helper: the compiled one
        return self.compiled._numba_type_

    def __call__(self, *args):
        if self._python is None:
            self._python = njit(**OPTIONS)(self.py_func)
        return self._python(*args)


STAGE_AHEAD = (
    "imunav.fusion.measurements.magnetic_heading", "imunav.fusion.measurements.nonholonomic",
    "imunav.fusion.measurements.zero_rotation", "imunav.fusion.measurements.zero_velocity",
    "imunav.fusion.measurements.gps_velocity", "imunav.fusion.ekf._apply_rows",
    "imunav.fusion.ekf._nis", "imunav.fusion.measurements.gps_position",
    "imunav.fusion.ekf._inject", "imunav.fusion.ekf.propagate",
    "imunav.fusion.ekf.build_transition", "imunav.fusion.ekf._scale_pieces",
    "imunav.fusion.ekf._accumulate")
"""What a first run's forked fusion stage compiles ahead while the helper process compiles
the strapdown and then ``filter_run`` (:func:`compile_helpers_ahead`): ``filter_run``'s
helpers in the reverse of the order its typing reaches them, so that the two processes
meet once (the helper compiles the first ones itself) instead of one waiting behind the
other at every helper."""

_AHEAD: list[_Helper] = []
"""The helpers declared with a signature, in declaration order."""


def helper(*argtypes):
    """A function the fusion's kernels call: ``numba.njit(**OPTIONS)`` without the Python
    wrapper (:class:`_Helper`). ``@helper`` alone: not cached (compiled with its caller);
    ``@helper(F8_1D, I8, ...)``: its one signature declared, cached on disk, compiled
    ahead by another process in a first run (:func:`compile_helpers_ahead`)."""
    if len(argtypes) == 1 and callable(argtypes[0]) and not isinstance(argtypes[0], types.Type):
        return _Helper(argtypes[0])
    return lambda fn: _Helper(fn, argtypes)


def compile_helpers_ahead(names: tuple[str, ...]) -> int:
    """In a first run's forked fusion stage, before it waits for the helper process's
    filter: compile the declared helpers ``names`` (``module.qualname``, in this order)
    that are missing from the disk cache and that no other process holds, each under
    its lock, so that the filter's compile loads them. Returns how many it compiled;
    nothing outside a first run."""
    from .. import _jit

    if not _jit._LOCK_DIR:
        return 0
    by_name = {h.name: h for h in _AHEAD}
    done = 0
    for name in names:
        h = by_name.get(name)
        if h is None or h.compiled.overloads:
            continue
        if _jit.compile_if_free(h.name, lambda h=h: h.compiled.compile(h.argtypes)):
            done += 1
    return done
