"""Thread control and thread-parallel primitives whose results do not depend on the thread count.

Every threaded kernel here and in the physics modules follows two rules, so a step gives the
same bits on 1, 2 or 64 threads:

* **gather, not scatter**: a particle sums the terms of its own incident springs, in spring
  order, through an adjacency built once per model (``incidence``); no two threads add into
  the same particle.  Summed in spring order from the same start, the gather gives exactly
  the bits of the serial scatter loop (``out[a] += f; out[b] -= f``), so a serial kernel can
  stand for the threaded one on a single thread;
* **reductions over fixed chunks**: a sum is the in-order sum of partial sums over chunks of
  ``CHUNK`` rows, a size that does not depend on the thread count, and the serial kernels
  sum the same way.

Kernels are compiled without fast-math, so the compiler may not reassociate a sum either;
those called from a fast-math function say ``fastmath=False`` explicitly, since numba
otherwise compiles a callee with its caller's fast-math.
``use_threads`` sets how many threads the next kernels use; with one, the serial kernels run
and numba's thread pool is never started (a forked sweep worker must not inherit it).
"""
from __future__ import annotations

import os

# numba's OpenMP threads sleep at a barrier instead of spinning: on a host shared with other
# work a spinning thread holds a core the descheduled partner needs, and a threaded step took
# many times the one-thread step (docs/threads.md); set it to ACTIVE to spin on a quiet host
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import numba  # noqa: E402 (after the OpenMP setting, which is read when its library loads)
import numpy as np
from numba import njit, prange

#: rows (particles or springs) per chunk of a reduction
CHUNK = 256
#: fewer particles than this and a step stays on one thread: the threads' start-up and
#: synchronisation cost more than they save (measured: docs/threads.md)
SMALL_SCENE_PARTICLES = 1500

_in_use = 1  # the threads the kernels use now (``use_threads``)
_default = None  # the threads of a Simulation given none (None: every core)


def available_threads() -> int:
    """The most threads a kernel may use: numba's pool size (the cores, or NUMBA_NUM_THREADS)."""
    return int(numba.config.NUMBA_NUM_THREADS)


def check_threads(value, name: str = "threads") -> int:
    """``value`` as a thread count; ValueError naming ``name`` unless an integer in [1, cores].

    More threads than numba's pool are refused, not clamped: numba cannot run them."""
    most = available_threads()
    ok = not isinstance(value, bool) and isinstance(value, (int, np.integer)) and 1 <= value <= most
    if not ok:
        raise ValueError(f"{name}: must be an integer in [1, {most}] (the threads this machine runs; "
                         f"got {value!r})")
    return int(value)


def set_default_threads(count: int | None) -> None:
    """The threads of a step that asks for none (None: every core); ``bench`` sets 1 so its
    single-thread sections stay single-threaded."""
    global _default
    _default = None if count is None else check_threads(count)


def threads_for(num_particles: int, requested: int | None = None) -> int:
    """The threads a step of a scene of ``num_particles`` uses: ``requested`` (None: the
    default, every core), or one below ``SMALL_SCENE_PARTICLES`` where threads do not pay."""
    wanted = requested if requested is not None else _default if _default is not None else available_threads()
    return 1 if num_particles < SMALL_SCENE_PARTICLES else wanted


def use_threads(count: int) -> None:
    """Run the following kernels on ``count`` threads (1: the serial kernels)."""
    global _in_use
    if count > 1:
        numba.set_num_threads(count)  # numba keeps it per calling thread: set it every time
    _in_use = count


def threads_in_use() -> int:
    return _in_use


def threaded() -> bool:
    """True when the threaded kernels are to run."""
    return _in_use > 1


def chunks(rows: int) -> int:
    """How many ``CHUNK``-row chunks cover ``rows`` rows."""
    return (rows + CHUNK - 1) // CHUNK


# --- the adjacency -------------------------------------------------------------------------
class Incidence:
    """Each particle's incident springs in spring order, built once per model.

    Particle i's springs are ``spring[offsets[i]:offsets[i + 1]]`` with ``sign`` +1 where i
    is the spring's first end (a) and -1 where it is the second (b); ``force``, ``blocks``
    and ``share`` are per-spring buffers the threaded kernels write before they gather (shared
    by every simulation of one model: two of them must not step at once in two threads)."""

    def __init__(self, ends: np.ndarray, num_particles: int):
        flat = np.ascontiguousarray(ends).reshape(-1)
        order = np.argsort(flat, kind="stable")  # by particle, then spring order within it
        self.spring = (order // 2).astype(np.int64)
        self.sign = np.where(order % 2 == 0, 1.0, -1.0)
        self.offsets = np.zeros(num_particles + 1, dtype=np.int64)
        np.cumsum(np.bincount(flat, minlength=num_particles), out=self.offsets[1:])
        self.force = np.zeros((ends.shape[0], 3))
        self.share = np.zeros((ends.shape[0], 6))


_incidences: dict = {}  # id(ends) -> (ends, Incidence); holding ends keeps its id unique
_KEPT = 4  # models whose adjacency is kept (a sweep or a test builds many, one at a time)


def incidence(ends: np.ndarray, num_particles: int) -> Incidence:
    """The ``Incidence`` of springs ``ends`` (S, 2) over ``num_particles``, built on first use.

    Keyed by the array itself (a model's ``spring_ends`` is read-only and outlives its
    steps; ``set_material`` keeps it), so every kernel of one model shares one adjacency."""
    entry = _incidences.get(id(ends))
    if entry is not None and entry[0] is ends and entry[1].offsets.shape[0] == num_particles + 1:
        return entry[1]
    adjacency = Incidence(ends, num_particles)
    while len(_incidences) >= _KEPT:
        _incidences.pop(next(iter(_incidences)))
    _incidences[id(ends)] = (ends, adjacency)
    return adjacency


@njit(inline="always")
def gather_rows(lo, hi, offsets, spring, sign, per_spring, start, out):
    """out[i] = start[i] + sum of sign * per_spring[s] over i's springs s (3 columns), i in [lo, hi)."""
    for i in range(lo, hi):
        f0 = start[i, 0]
        f1 = start[i, 1]
        f2 = start[i, 2]
        for e in range(offsets[i], offsets[i + 1]):
            s = spring[e]
            g = sign[e]
            f0 += g * per_spring[s, 0]
            f1 += g * per_spring[s, 1]
            f2 += g * per_spring[s, 2]
        out[i, 0] = f0
        out[i, 1] = f1
        out[i, 2] = f2


# --- vector operations ---------------------------------------------------------------------
@njit(inline="always")
def _dot_rows(lo, hi, a, b):
    total = 0.0
    for i in range(lo, hi):
        total += a[i, 0] * b[i, 0] + a[i, 1] * b[i, 1] + a[i, 2] * b[i, 2]
    return total


@njit(cache=True, nogil=True, fastmath=False)  # explicit: not inherited from a fast-math caller
def dot(a, b):
    """Sum of a * b over (N, 3) arrays: chunk sums added in order (``dot_threaded``'s bits)."""
    n = a.shape[0]
    total = 0.0
    for c in range((n + CHUNK - 1) // CHUNK):
        total += _dot_rows(c * CHUNK, min(n, c * CHUNK + CHUNK), a, b)
    return total


@njit(cache=True, nogil=True, parallel=True, fastmath=False)
def dot_threaded(a, b):
    """``dot`` with the chunks spread over the threads."""
    n = a.shape[0]
    count = (n + CHUNK - 1) // CHUNK
    partial = np.empty(count)
    for c in prange(count):
        partial[c] = _dot_rows(c * CHUNK, min(n, c * CHUNK + CHUNK), a, b)
    total = 0.0
    for c in range(count):
        total += partial[c]
    return total


def dot_product(a, b) -> float:
    """``dot`` on the threads in use."""
    return dot_threaded(a, b) if _in_use > 1 else dot(a, b)


@njit(cache=True, nogil=True, parallel=True)
def _axpy_threaded(x, h, v, out):
    n = x.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        for i in range(c * CHUNK, min(n, c * CHUNK + CHUNK)):
            for k in range(3):
                out[i, k] = x[i, k] + h * v[i, k]


def axpy(x, h, v):
    """x + h v for (N, 3) arrays, a new array (numpy's bits: h v rounded, then added)."""
    if _in_use == 1:
        return x + h * v
    out = np.empty_like(x)
    _axpy_threaded(x, h, v, out)
    return out


@njit(cache=True, nogil=True, parallel=True)
def _rk4_sum_threaded(y0, h6, k1, k2, k3, k4, out):
    n = y0.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        for i in range(c * CHUNK, min(n, c * CHUNK + CHUNK)):
            for k in range(3):
                out[i, k] = y0[i, k] + h6 * (k1[i, k] + 2.0 * k2[i, k] + 2.0 * k3[i, k] + k4[i, k])


def rk4_sum(y0, h6, k1, k2, k3, k4):
    """y0 + h6 (k1 + 2 k2 + 2 k3 + k4), a new array, in numpy's order of operations."""
    if _in_use == 1:
        return y0 + h6 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    out = np.empty_like(y0)
    _rk4_sum_threaded(y0, h6, k1, k2, k3, k4, out)
    return out


@njit(cache=True, nogil=True, parallel=True)
def _accelerations_threaded(force, inv_mass, gravity, out):
    n = force.shape[0]
    for c in prange((n + CHUNK - 1) // CHUNK):
        for i in range(c * CHUNK, min(n, c * CHUNK + CHUNK)):
            for k in range(3):
                out[i, k] = force[i, k] * inv_mass[i, 0] + gravity[k]


@njit(cache=True, nogil=True)
def _accelerations_serial(force, inv_mass, gravity, out):
    for i in range(force.shape[0]):
        for k in range(3):
            out[i, k] = force[i, k] * inv_mass[i, 0] + gravity[k]


def accelerations_into(force, inv_mass, gravity, out) -> None:
    """out = f / m + g (m/s^2) in place, ``out`` (N, 3) C-contiguous: one compiled pass (numpy's
    broadcast add of the (3,) gravity row cost several times the multiply before it)."""
    if _in_use == 1:
        _accelerations_serial(force, inv_mass, gravity, out)
    else:
        _accelerations_threaded(force, inv_mass, gravity, out)


def accelerations(force, inv_mass, gravity):
    """f / m + g (m/s^2) for forces (N, 3), inverse masses (N, 1) and gravity (3,), a new array."""
    if _in_use == 1:
        return force * inv_mass + gravity
    out = np.empty_like(force)
    _accelerations_threaded(force, inv_mass, gravity, out)
    return out
