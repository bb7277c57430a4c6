"""Thread control and thread-parallel primitives whose results do not depend on the thread count.

Every threaded kernel here and in the physics modules follows two rules, so a step gives the
same bits on 1, 2 or 64 threads:

* **each particle in one thread, its terms in spring order**: the particles are cut into
  contiguous blocks, one per thread (``SpringBlocks``, built once per model and thread
  count); a block's thread scatters the springs it owns and takes the terms of the springs
  crossing into it, so no two threads add into the same particle, and every particle adds
  its springs' terms in spring order from the same start: exactly the serial scatter loop's
  additions (``out[a] += f; out[b] -= f``) for any cut, so a serial kernel can stand for
  the threaded one on a single thread;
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

import math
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


# --- the blocks of particles -----------------------------------------------------------
class SpringBlocks:
    """The particles cut into contiguous blocks, one per thread, and each block's springs.

    Block k holds particles ``particles[k]:particles[k + 1]`` and owns the springs whose first
    end is among them, ``springs[k]:springs[k + 1]`` (the model sorts springs by first end);
    of those, the ones before ``inside[k]`` have their second end in the block too.
    Its other springs, those whose second end is in the block and first end is not, are
    ``incoming[inbound[k]:inbound[k + 1]]`` in spring order, the ones owned by earlier blocks
    before ``later[k]`` and those of later blocks from it.  A block's pass adds the earlier
    incoming springs' terms, then its own springs' in order, then the later incoming ones: each
    particle thus takes its springs' terms in spring order, the serial scatter's additions
    exactly, for any cut.  A spring crossing a cut is evaluated by both blocks (same bits)."""

    def __init__(self, ends: np.ndarray, num_particles: int, count: int):
        first = np.ascontiguousarray(ends[:, 0])
        owned = np.bincount(first, minlength=num_particles)
        if len(first) == 0 or (np.diff(first) < 0).any():
            count = 1  # unsorted springs: one block is the serial scatter itself
        # cuts at equal shares of the owned springs, the bulk of a block's work
        share = np.cumsum(owned)
        cuts = np.searchsorted(share, np.arange(1, count) * (len(first) / count), side="left") + 1
        self.particles = np.unique(np.concatenate(([0], np.minimum(cuts, num_particles), [num_particles])))
        self.particles = self.particles.astype(np.int64)
        self.count = len(self.particles) - 1
        self.springs = np.searchsorted(first, self.particles, side="left").astype(np.int64)
        block = np.searchsorted(self.particles, np.arange(num_particles), side="right") - 1
        block_a = block[first]
        block_b = block[ends[:, 1]]
        # own springs before ``inside[k]`` all have their second end in the block too, so
        # their pass need not check it
        crossing = np.flatnonzero(block_a != block_b)
        leaving = np.append(crossing, len(first))[np.searchsorted(crossing, self.springs[:-1])]
        self.inside = np.minimum(leaving, self.springs[1:]).astype(np.int64)
        later = block_a[crossing] > block_b[crossing]
        order = np.lexsort((crossing, later, block_b[crossing]))
        self.incoming = crossing[order].astype(np.uint64)
        received = block_b[crossing][order]
        self.inbound = np.searchsorted(received, np.arange(self.count + 1), side="left").astype(np.int64)
        earlier = np.bincount(received[~later[order]], minlength=self.count)
        self.later = (self.inbound[:-1] + earlier).astype(np.int64)
        self.energy = np.zeros(len(first))  # per-spring energies (a buffer of the energy pass)

    def arrays(self):
        """The arrays the blocked kernels take, in their order."""
        return self.particles, self.springs, self.inside, self.incoming, self.inbound, self.later


_blocks: dict = {}  # (id(ends), count) -> (ends, SpringBlocks); holding ends keeps its id unique
_KEPT = 8  # plans kept (a sweep or a test builds many models, one at a time)


def spring_blocks(ends: np.ndarray, num_particles: int, count: int | None = None) -> SpringBlocks:
    """The ``SpringBlocks`` of springs ``ends`` (S, 2) over ``num_particles`` for ``count``
    threads (default: those in use), built on first use.

    Keyed by the array itself (a model's ``spring_ends`` is read-only and outlives its
    steps; ``set_material`` keeps it), so every kernel of one model shares one plan; its
    ``energy`` buffer is shared too (two simulations of one model must not step at once in
    two threads)."""
    count = _in_use if count is None else count
    key = (id(ends), count)
    entry = _blocks.get(key)
    if entry is not None and entry[0] is ends and entry[1].particles[-1] == num_particles:
        return entry[1]
    plan = SpringBlocks(ends, num_particles, count)
    while len(_blocks) >= _KEPT:
        _blocks.pop(next(iter(_blocks)))
    _blocks[key] = (ends, plan)
    return plan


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


@njit(inline="always")
def _speed_rows(lo, hi, x, v):
    """Whether rows [lo, hi) of x and v are all finite, and the largest |v_i|^2 among them."""
    finite = True
    largest = 0.0
    for i in range(lo, hi):
        for k in range(3):
            if not (math.isfinite(x[i, k]) and math.isfinite(v[i, k])):
                finite = False
        speed2 = v[i, 0] * v[i, 0] + v[i, 1] * v[i, 1] + v[i, 2] * v[i, 2]
        if speed2 > largest:
            largest = speed2
    return finite, largest


@njit(cache=True, nogil=True)
def _speed_check(x, v):
    return _speed_rows(0, x.shape[0], x, v)


@njit(cache=True, nogil=True, parallel=True)
def _speed_check_threaded(x, v):
    n = x.shape[0]
    count = (n + CHUNK - 1) // CHUNK
    finite = np.empty(count, dtype=np.bool_)
    largest = np.empty(count)
    for c in prange(count):
        finite[c], largest[c] = _speed_rows(c * CHUNK, min(n, c * CHUNK + CHUNK), x, v)
    every = True
    top = 0.0
    for c in range(count):
        every = every and finite[c]
        if largest[c] > top:
            top = largest[c]
    return every, top


def speed_check(x, v) -> tuple:
    """(whether every position and velocity (N, 3) is finite, the largest squared speed
    (m^2/s^2)) in one pass, on the threads in use (a maximum has no order to keep)."""
    finite, largest = (_speed_check_threaded if _in_use > 1 else _speed_check)(x, v)
    return bool(finite), float(largest)
