"""A bounded LRU cache of exact solvers, so that repeated :func:`twin.solvers.integrate.solve`
calls on the same model pay for the integration only.

Building an :class:`~twin.solvers.exact.solver.ExactSolver` factors every contact regime of the
system (eigendecompositions, tabulated maps: 20-30 ms on the rig), which is far more than one
run of experiment II (~3 ms). The cache is keyed on a hash of everything the solver reads from the
system: the name (used in its messages), M, C and K (dtype, shape and bytes), the clearance
definitions and any other field a model adds (so new contact laws are keyed without code
changes); only fields known to be metadata the solver never reads are left out. The backend is
part of the key. Entries are evicted least recently used beyond :func:`set_maxsize` entries.

The compiled kernel is loaded (numba reads its on-disk cache, or compiles) on the first call of a
process; :func:`cached_solver` warms it with a one-sample run and reports that time separately,
so ``solve_wall_s`` of the first run in a process is the integration alone.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import threading
import time
import weakref
from collections import OrderedDict
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Generic, TypeVar

import numpy as np

from twin.errors import SolverError
from twin.model.system import System
from twin.solvers.exact import solver as exact_solver

# System fields that no solver reads (reports, modal names, the rig's load and vehicle data);
# everything else is part of the key, including fields added later.
_METADATA_FIELDS = frozenset({
    "channels", "params_path", "mode_groups", "mode_pairs", "load", "vehicle", "gear",
    "reduction",
})
DEFAULT_MAXSIZE = 32
_KEY_MEMO = 256

_K = TypeVar("_K")
_V = TypeVar("_V")


class BoundedMemo(Generic[_K, _V]):
    """A per-process memo of at most ``maxsize`` entries, the oldest dropped first; thread-safe.

    For values derived from a model (keyed with :func:`system_key`) that are cheap to rebuild:
    ``get_or_make`` builds outside the lock, and of two threads building the same key the first
    stored value wins.
    """

    def __init__(self, maxsize: int) -> None:
        self._maxsize = maxsize
        self._entries: dict[_K, _V] = {}
        self._lock = threading.Lock()

    def get_or_make(self, key: _K, make: Callable[[], _V]) -> _V:
        value = self._entries.get(key)
        if value is None:
            value = make()
            with self._lock:
                if key not in self._entries and len(self._entries) >= self._maxsize:
                    self._entries.pop(next(iter(self._entries)))
                value = self._entries.setdefault(key, value)
        return value

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()

    def __len__(self) -> int:
        return len(self._entries)


@dataclass(frozen=True)
class SetupTiming:
    """One-off costs of getting a solver (seconds); zero when it came from the cache."""

    kernel_load_s: float
    factorisation_s: float
    cached: bool


@dataclass(frozen=True)
class CacheInfo:
    hits: int
    misses: int
    size: int
    maxsize: int


class _State:
    def __init__(self) -> None:
        self.entries: OrderedDict[bytes, exact_solver.ExactSolver] = OrderedDict()
        self.maxsize = DEFAULT_MAXSIZE
        self.hits = 0
        self.misses = 0
        self.kernel_warm = False
        self.lock = threading.Lock()
        # (id, backend) -> (weak reference, key): the object is checked, so a reused id misses
        self.keys: dict[tuple[int, str], tuple[weakref.ref[System], bytes]] = {}


_STATE = _State()


def system_key(system: System, backend: str = "auto") -> bytes:
    """Digest of what the exact solver reads from ``system`` (see the module doc).

    Remembered per System object (Systems are frozen: a model is rebuilt, never edited), so a
    loop over one model hashes it once.
    """
    memo = _STATE.keys.get((id(system), backend))
    if memo is not None and memo[0]() is system:
        return memo[1]
    key = _digest(system, backend)
    if len(_STATE.keys) >= _KEY_MEMO:
        _STATE.keys.clear()
    _STATE.keys[(id(system), backend)] = (weakref.ref(system), key)
    return key


def _digest(system: System, backend: str) -> bytes:
    h = hashlib.blake2b(digest_size=20)
    h.update(backend.encode())
    for f in dataclasses.fields(system):
        if f.name not in _METADATA_FIELDS:
            h.update(f.name.encode())
            _feed(h, getattr(system, f.name))
    return h.digest()


def _feed(h: Any, obj: object) -> None:
    if isinstance(obj, np.ndarray):
        h.update(f"a{obj.dtype.str}{obj.shape}".encode())
        h.update(np.ascontiguousarray(obj).tobytes())
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        h.update(type(obj).__qualname__.encode())
        for f in dataclasses.fields(obj):
            h.update(f.name.encode())
            _feed(h, getattr(obj, f.name))
    elif isinstance(obj, tuple | list):
        h.update(f"t{len(obj)}".encode())
        for item in obj:
            _feed(h, item)
    elif isinstance(obj, Mapping):
        h.update(f"m{len(obj)}".encode())
        for k in sorted(obj, key=repr):
            _feed(h, k)
            _feed(h, obj[k])
    else:  # numbers, strings, None: repr round-trips floats exactly
        h.update(f"{type(obj).__name__}:{obj!r};".encode())


def cached_solver(
    system: System, backend: str = "auto"
) -> tuple[exact_solver.ExactSolver, SetupTiming]:
    """The exact solver of ``system`` from the cache, built (and cached) on a miss."""
    key = system_key(system, backend)
    st = _STATE
    with st.lock:  # solve() may run on several threads (the live twin, dashboards)
        found = st.entries.get(key)
        if found is not None:
            st.entries.move_to_end(key)
            st.hits += 1
            return found, SetupTiming(0.0, 0.0, True)
        st.misses += 1
    kernel_s = 0.0
    if not st.kernel_warm and backend != "numpy":
        t0 = time.perf_counter()
        exact_solver._load_kernel()  # importing numba and the kernel module: a one-off cost
        kernel_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    solver = exact_solver.ExactSolver(system, backend)
    factor_s = time.perf_counter() - t0
    if not st.kernel_warm and solver.backend == "numba":
        kernel_s += _warm(solver)
        st.kernel_warm = True
    with st.lock:
        if st.maxsize > 0:
            st.entries[key] = solver
            while len(st.entries) > st.maxsize:
                st.entries.popitem(last=False)
    return solver, SetupTiming(kernel_s, factor_s, False)


def _warm(solver: exact_solver.ExactSolver) -> float:
    """Load the compiled kernel with a one-sample run from rest; returns its wall time."""
    n = solver.system.n_dof
    state = tuple(0 for _ in solver.system.clearances)
    t0 = time.perf_counter()
    # That regime may be singular for a model: the kernel is loaded all the same.
    with contextlib.suppress(SolverError):
        solver.run(np.zeros(n), np.zeros(n), state, np.array([0.0]), np.zeros((1, n)),
                   np.array([0.0]), 1e-6)
    return time.perf_counter() - t0


def set_maxsize(n: int) -> None:
    """Bound the cache to ``n`` solvers (0: no caching); evicts the oldest beyond it."""
    if n < 0:
        raise SolverError(f"solver cache size {n} must be >= 0")
    _STATE.maxsize = n
    while len(_STATE.entries) > n:
        _STATE.entries.popitem(last=False)


def evict(system: System, backend: str = "auto") -> None:
    """Drop ``system``'s solver from the cache (a fit's one-off models: each holds its regime
    tables, up to a few hundred MB on the larger rigs)."""
    key = system_key(system, backend)
    with _STATE.lock:
        _STATE.entries.pop(key, None)


def clear() -> None:
    """Drop every cached solver and reset the counters (the kernel stays loaded)."""
    _STATE.entries.clear()
    _STATE.hits = _STATE.misses = 0


def cache_info() -> CacheInfo:
    st = _STATE
    return CacheInfo(st.hits, st.misses, len(st.entries), st.maxsize)
