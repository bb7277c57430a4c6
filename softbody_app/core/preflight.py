"""Checks of a scene before any work starts: step count, start state, memory and time.

Everything here is arithmetic on the scene (and, for the start checks, the particle
positions alone): no model is built, so a body too large for the machine is refused in
well under a second instead of being killed by the kernel minutes later.  Each problem is a
``SceneError`` whose one-line message names the scene key and what is allowed.

The memory and time constants below are measured costs with a margin, so the estimate
errs on the side of refusing (``tests/test_bad_input.py`` checks it against a measured
run); for large implicit bodies the time is a lower bound.  The measurements:
docs/robustness.md ("Memory per body", "Time per run").
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from . import lattice
from .errors import SceneError

#: bytes per spring (ends, rest length, coefficients, per-step scratch, sort buffers at build)
BYTES_PER_SPRING = {"explicit-euler": 160, "midpoint": 160, "rk4": 160, "implicit-euler": 220,
                    # plus the stages: 7 (13) slopes of 6 floats a particle, ~13 springs a particle
                    "dopri5": 190, "dop853": 210}
#: bytes per particle (positions, velocities, masses, forces, stage buffers, Hessian diagonal)
BYTES_PER_PARTICLE = 600
#: one stored trajectory frame: x and v, 3 float64 each, held twice while the file is written
BYTES_PER_FRAME_PARTICLE = 2 * 2 * 3 * 8
#: the interpreter, numpy, scipy and the compiled kernels
BASE_BYTES = 200 * 2 ** 20
#: seconds per spring per step: the perf bench's default-scene cost over its 12876 springs
SECONDS_PER_SPRING_STEP = {"explicit-euler": 0.153e-3 / 12876, "midpoint": 0.270e-3 / 12876,
                           "rk4": 0.490e-3 / 12876, "implicit-euler": 2.64e-3 / 12876,
                           # a lower bound: one step of 6 (12) evaluations per dt, at rk4's cost each
                           "dopri5": 6 / 4 * 0.490e-3 / 12876, "dop853": 12 / 4 * 0.490e-3 / 12876}
#: seconds per step whatever the size (Python and kernel-call overhead), from an n = 2 cube
#: (docs/robustness.md)
SECONDS_PER_STEP = {"explicit-euler": 0.03e-3, "midpoint": 0.05e-3, "rk4": 0.05e-3,
                    "implicit-euler": 0.08e-3}
#: a run estimated longer than this (s) says so on stderr before it starts
LONG_RUN_SECONDS = 10.0
#: dt below duration times this cannot move the float64 clock near the end (a few ulps)
CLOCK_RESOLUTION = 1e-15
#: two step counts this close (relative) are the same whole number
_WHOLE = 1e-9


def spring_count(n: int, springs=None) -> int:
    """Springs of an n-cube: structural 3n^2(n-1), shear 6n(n-1)^2 + 4(n-1)^3, bending 3n^2(n-2).

    ``springs`` (a scene's ``Springs``) leaves out the types with neither spring nor damper,
    as ``build_model`` does.
    """
    counts = {"structural": 3 * n * n * (n - 1),
              "shear": 6 * n * (n - 1) ** 2 + 4 * (n - 1) ** 3,
              "bending": 3 * n * n * max(n - 2, 0)}
    total = 0
    for name, count in counts.items():
        params = getattr(springs, name, None) if springs is not None else None
        if params is not None and params.stiffness == 0.0 and params.damping == 0.0:
            continue
        total += count
    return total


def whole_steps(duration: float, dt: float) -> tuple[int, bool]:
    """(steps, exact): the whole steps of ``dt`` that fit in ``duration`` (s).

    ``exact`` is False where the duration is not a whole number of steps; the run is then
    shortened to ``steps * dt`` (never lengthened past the duration).
    """
    ratio = duration / dt
    nearest = round(ratio)
    if abs(ratio - nearest) <= _WHOLE * max(1.0, ratio):
        return int(nearest), True
    return int(math.floor(ratio)), False


def check_duration(solver) -> None:
    """Refuse a step longer than the run (it would simulate nothing) or one too small for
    the float64 clock to advance by at the end of the run."""
    if solver.duration > 0 and solver.dt > solver.duration * (1 + _WHOLE):
        raise SceneError(f"solver.dt: must be at most solver.duration = {solver.duration:g} s "
                         f"(got {solver.dt:g} s, which would take no step)")
    smallest = solver.duration * CLOCK_RESOLUTION
    if solver.dt < smallest:
        raise SceneError(f"solver.dt: must be at least {smallest:.3g} s for a duration of "
                         f"{solver.duration:g} s (got {solver.dt:g} s: t + dt would round back to t)")


@dataclass(frozen=True)
class Estimate:
    """What a run will need: counts, memory (bytes) and wall time (s) of its stepping."""
    particles: int
    springs: int
    steps: int
    frames: int
    memory: int
    seconds: float

    def describe(self) -> str:
        return (f"{self.particles} particles, {self.springs} springs, {self.steps} steps: "
                f"about {format_bytes(self.memory)} of memory and {format_seconds(self.seconds)}")


def format_bytes(count: float) -> str:
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if count < 1000 or unit == "PB":
            return f"{count:.3g} {unit}"
        count /= 1000
    raise AssertionError


def format_seconds(seconds: float) -> str:
    if seconds < 120:
        return f"{seconds:.3g} s"
    if seconds < 2 * 3600:
        return f"{seconds / 60:.3g} min"
    if seconds < 3 * 86400:
        return f"{seconds / 3600:.3g} h"
    if seconds < 365 * 86400:
        return f"{seconds / 86400:.3g} days"
    return f"{seconds / (365 * 86400):.2g} years"


def memory_needed(n: int, integrator: str, frames: int = 0, springs=None) -> int:
    particles = n ** 3
    return (BASE_BYTES + BYTES_PER_PARTICLE * particles
            + BYTES_PER_SPRING.get(integrator, 220) * spring_count(n, springs)
            + BYTES_PER_FRAME_PARTICLE * particles * frames)


def estimate(scene, frames: int = 0) -> Estimate:
    """The run's size before a model is built; ``frames`` trajectory frames held in memory."""
    solver = scene.solver
    particles, springs = scene_counts(scene)
    steps = whole_steps(solver.duration, solver.dt)[0]
    per_step = (SECONDS_PER_SPRING_STEP.get(solver.integrator, 2.64e-3 / 12876) * max(springs, particles)
                + SECONDS_PER_STEP.get(solver.integrator, 0.08e-3) * len(scene.bodies))
    seconds = per_step * steps
    memory = (BASE_BYTES + BYTES_PER_PARTICLE * particles
              + BYTES_PER_SPRING.get(solver.integrator, 220) * springs
              + BYTES_PER_FRAME_PARTICLE * particles * frames)
    return Estimate(particles, springs, steps, frames, memory, seconds)


#: a lattice larger than this many points is counted by formula, not built, before the run
_COUNT_BY_FORMULA = 2_000_000


def body_counts(spec, path: str = "body") -> tuple[int, int]:
    """(particles, springs) of one body spec without building it where it would be large."""
    if spec.shape == "cube":
        n = spec.n
        particles = n ** 3
        springs = spring_count(n, None if spec.uses_material else spec.springs)
        return particles, springs
    if spec.shape == "box" or (spec.shape == "sphere" and _sphere_bound(spec) > _COUNT_BY_FORMULA):
        dims = spec.dims if spec.shape == "box" else (_sphere_side(spec),) * 3
        particles = dims[0] * dims[1] * dims[2]
        springs = 0
        for name, offsets in lattice.SPRING_OFFSETS.items():
            if not spec.uses_material:
                params = getattr(spec.springs, name)
                if params.stiffness == 0.0 and params.damping == 0.0:
                    continue
            for off in offsets:
                springs += math.prod(max(d - abs(o), 0) for d, o in zip(dims, off))
        if spec.shape == "sphere":  # the ball's share of its bounding cube
            share = math.pi / 6.0
            return int(particles * share), int(springs * share)
        return particles, springs
    from . import bodies
    coords = bodies.layout(spec, path).lattice
    springs = sum(len(bodies.lattice_springs(coords, offsets)) for offsets in lattice.SPRING_OFFSETS.values())
    return len(coords), springs


def _sphere_side(spec) -> int:
    return 2 * int(spec.radius / (spec.spacing or spec.radius / 4.5) + 1e-9) + 1


def _sphere_bound(spec) -> int:
    return _sphere_side(spec) ** 3


def body_key(scene, index: int) -> str:
    """How messages name a scene's body: ``body`` in a scene of one, else ``bodies[i]``."""
    return "body" if len(scene.bodies) == 1 else f"bodies[{index}]"


def scene_counts(scene) -> tuple[int, int]:
    counts = [body_counts(b, body_key(scene, i)) for i, b in enumerate(scene.bodies)]
    return sum(c[0] for c in counts), sum(c[1] for c in counts)


def available_memory() -> int | None:
    """``MemAvailable`` of /proc/meminfo in bytes (None where there is no such file)."""
    try:
        with open("/proc/meminfo", encoding="ascii") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        return None
    return None


def largest_n(integrator: str, available: int, frames: int = 0, springs=None) -> int:
    """The largest particles-per-edge count whose run fits in ``available`` bytes (1 if none)."""
    low, high = 1, 2
    while memory_needed(high, integrator, frames, springs) <= available:
        low, high = high, high * 2
    while high - low > 1:
        mid = (low + high) // 2
        if memory_needed(mid, integrator, frames, springs) <= available:
            low = mid
        else:
            high = mid
    return low


def check_memory(scene, frames: int = 0, available: int | None = None) -> Estimate:
    """The estimate, or ``SceneError`` (on body.n, or the largest body) where the run cannot
    fit in memory."""
    found = estimate(scene, frames)
    if available is None:
        available = available_memory()
    if available is not None and found.memory > available:
        bare = found.memory - BYTES_PER_FRAME_PARTICLE * found.particles * frames
        if frames and bare <= available:  # the body fits; the trajectory kept in memory does not
            raise SceneError(f"stored frames: {frames} frames of the trajectory need about "
                             f"{format_bytes(found.memory - bare)} of memory but "
                             f"{format_bytes(available - bare)} is left; store fewer "
                             f"(a larger save-every, a shorter solver.duration)")
        stored = f" with {frames} stored frames" if frames else ""
        if len(scene.bodies) == 1 and scene.body.shape == "cube":
            fits = largest_n(scene.solver.integrator, available, frames, scene.springs)
            hint = (f"the largest n that fits is {fits}" if fits >= 2
                    else "no n >= 2 fits")
            raise SceneError(f"body.n: {scene.body.n} needs about {format_bytes(found.memory)} of memory "
                             f"({found.particles} particles, {found.springs} springs{stored}) but "
                             f"{format_bytes(available)} is available; {hint}")
        counts = [body_counts(b, body_key(scene, i))[0] for i, b in enumerate(scene.bodies)]
        largest = int(np.argmax(counts))
        key = {"cube": "n", "box": "dims", "sphere": "spacing", "mesh": "spacing"}[scene.bodies[largest].shape]
        raise SceneError(f"bodies[{largest}].{key}: the scene needs about {format_bytes(found.memory)} of "
                         f"memory ({found.particles} particles, {found.springs} springs{stored}; this body "
                         f"{counts[largest]} particles) but {format_bytes(available)} is available; "
                         f"use fewer particles (a coarser lattice)")
    return found


def start_positions(scene) -> np.ndarray:
    return body_start(scene.body)[0]


def body_start(spec, path: str = "body") -> tuple[np.ndarray, np.ndarray]:
    """A body's start positions and the centres of its lattice cells (m), without a model."""
    rotation = lattice.rotation_matrix(spec.rotation_axis, spec.rotation)
    if spec.shape == "cube":
        n = spec.n
        x = lattice.cube_positions(n, spec.size, spec.center, rotation)
        cells = x.reshape(n, n, n, 3)
        centres = (cells[:-1, :-1, :-1] + cells[1:, 1:, 1:]).reshape(-1, 3) / 2.0 if n > 1 else x[:0]
        return x, centres
    from . import bodies
    lay = bodies.layout(spec, path)
    place = lambda c: np.asarray(spec.center) + (lay.offset + c * lay.spacing) @ rotation.T  # noqa: E731
    return place(lay.lattice), place(bodies.complete_cells(lay.lattice) + 0.5)


def check_start(scene, speed_limit: float) -> None:
    """Refuse a start that no time step can run: inside a collider, or faster than the limit.

    The depth is measured at the particles and at the centres of the lattice cells, so that a
    cube straddling a small ball (no particle inside it) is caught too.  Up to the contact
    tolerance is allowed: that is a resting contact, not a penetration.
    """
    from .model import build_collider  # model imports scene; scene must not import this

    one = len(scene.bodies) == 1
    for b, body in enumerate(scene.bodies):
        prefix = body_key(scene, b)
        x, centres = body_start(body, prefix)
        omega = np.asarray(body.angular_velocity, float)
        linear = float(np.linalg.norm(body.velocity))
        v = np.asarray(body.velocity, float) + np.cross(omega, x - np.asarray(body.center))
        speed = float(np.sqrt(np.max(np.einsum("ij,ij->i", v, v))))
        if speed > speed_limit:
            key = f"{prefix}.velocity" if linear > speed_limit else f"{prefix}.angular_velocity"
            raise SceneError(f"{key}: the start speed {speed:.3g} m/s exceeds the divergence speed limit "
                             f"{speed_limit:g} m/s (allowed: below it); no time step can run such a start")
        probes = np.concatenate([x, centres])
        tolerance = scene.contact.tolerance
        for i, spec in enumerate(scene.colliders):
            phi = build_collider(spec).signed_distance(probes)
            finite = phi[np.isfinite(phi)]
            depth = float(-finite.min()) if finite.size else 0.0
            if depth > tolerance:
                what = "the cube" if body.shape == "cube" and one else f"the {body.shape}"
                raise SceneError(f"{prefix}.center: {what} starts {depth:.3g} m inside collider "
                                 f"colliders[{i}] ({spec.type}); allowed: at most the contact tolerance "
                                 f"{tolerance:g} m (move {prefix}.center or the collider)")


def check_bodies_apart(scene) -> None:
    """Refuse bodies that start inside one another: a particle of one body in a complete
    lattice cell of another (contact could only push them apart violently)."""
    if len(scene.bodies) < 2:
        return
    from . import bodies

    frames = []
    for i, spec in enumerate(scene.bodies):
        lay = bodies.layout(spec, f"bodies[{i}]")
        rotation = lattice.rotation_matrix(spec.rotation_axis, spec.rotation)
        x = np.asarray(spec.center) + (lay.offset + lay.lattice * lay.spacing) @ rotation.T
        cells = bodies.complete_cells(lay.lattice)
        full = np.zeros(tuple(lay.lattice.max(axis=0) + 1), dtype=bool)
        full[tuple(cells.T)] = True
        frames.append((x, rotation, lay, full))
    for a, (xa, *_rest) in enumerate(frames):
        for b, (_xb, rotation, lay, full) in enumerate(frames):
            if a == b:
                continue
            local = ((xa - np.asarray(scene.bodies[b].center)) @ rotation - lay.offset) / lay.spacing
            cell = np.floor(local).astype(np.int64)
            ok = np.all((cell >= 0) & (cell < np.asarray(full.shape)), axis=1)
            inside = np.zeros(len(xa), dtype=bool)
            inside[ok] = full[tuple(cell[ok].T)]
            if inside.any():
                later, earlier = max(a, b), min(a, b)
                raise SceneError(f"bodies[{later}].center: bodies[{a}] starts inside bodies[{b}] "
                                 f"({int(inside.sum())} particles); allowed: bodies apart at the start "
                                 f"(move bodies[{later}].center away from bodies[{earlier}])")


def check_scene(scene, speed_limit: float | None = None, frames: int = 0,
                available: int | None = None) -> Estimate:
    """Every check of this module in order; the estimate, or ``SceneError``."""
    if speed_limit is None:
        from .simulation import SPEED_LIMIT as speed_limit
    check_duration(scene.solver)
    found = check_memory(scene, frames, available)
    check_start(scene, speed_limit)
    check_bodies_apart(scene)
    return found
