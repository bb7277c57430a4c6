"""Broad phase of body-on-body contact: candidate (point, triangle) pairs of different bodies.

``BodyBroadPhase(model).candidates(x0, x1, pad)`` returns the pairs of a boundary particle
(``model.boundary_particles``) and a surface triangle (``model.surface_triangles``) of
ANOTHER body (``model.body``, ``model.triangle_body``) whose swept boxes over the step
``x0 -> x1`` come within ``pad`` (m) of each other along every axis: the point's box spans
its start and end positions, the triangle's its three vertices' start and end positions,
so a fast motion within the step is not missed.  Every pair the narrow phase can need is
among them (a point that ends within ``pad`` of a triangle, or crosses it, is); most of
the others are not, so the narrow phase sees a few candidates per boundary particle.

How: a uniform grid stored as a spatial hash, built once a step in a compiled loop (counting
sort of the triangles' padded boxes into the cells they overlap), then each point's box
visits the cells it overlaps.  A pair that shares several cells is reported once, by the
cell holding the lower corner of the two boxes' intersection.  The cell is the mean
largest extent of the triangles' padded boxes (so a triangle covers about 2^3 cells),
recomputed each step so that a fast or stretched step still gets a sensible grid.  The
buffers are allocated once per model and grown (rarely, by doubling) when a step needs more.
The cost is linear in the boundary particles and triangles, not their product.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


def _next_power_of_two(value: int) -> int:
    return 1 << max(4, int(value - 1).bit_length())


@njit(inline="always")
def _hash(i, j, k, mask):
    # the usual three large primes (Teschner et al. 2003), masked to the table size
    return ((i * 73856093) ^ (j * 19349663) ^ (k * 83492791)) & mask


@njit(cache=True, nogil=True)
def _body_boxes(x0, x1, points, point_body, body_boxes):
    """body_boxes[b] = (lo xyz, hi xyz) of body b's boundary particles over the step."""
    body_boxes[:, :3] = math.inf
    body_boxes[:, 3:] = -math.inf
    for q in range(points.shape[0]):
        p = points[q]
        b = point_body[q]
        for d in range(3):
            body_boxes[b, d] = min(body_boxes[b, d], x0[p, d], x1[p, d])
            body_boxes[b, 3 + d] = max(body_boxes[b, 3 + d], x0[p, d], x1[p, d])


@njit(inline="always")
def _near_other_body(lx, ly, lz, hx, hy, hz, own, body_boxes, pad):
    """Whether the box (lx, ly, lz)-(hx, hy, hz) comes within ``pad`` of a body other than ``own``."""
    for b in range(body_boxes.shape[0]):
        if b == own:
            continue
        if (lx <= body_boxes[b, 3] + pad and hx >= body_boxes[b, 0] - pad
                and ly <= body_boxes[b, 4] + pad and hy >= body_boxes[b, 1] - pad
                and lz <= body_boxes[b, 5] + pad and hz >= body_boxes[b, 2] - pad):
            return True
    return False


@njit(cache=True, nogil=True)
def _triangle_boxes(x0, x1, triangles, triangle_body, body_boxes, pad, boxes, near):
    """Swept boxes of the triangles near another body, padded by ``pad``.

    boxes[t] = (lo xyz, hi xyz); near[:count] lists the triangles whose box comes within
    ``pad`` of another body's box (only they can pair with another body's point).  Returns
    (count, cell): cell is the grid's size, the mean largest extent of those boxes and at
    least 1/32 of the largest one (so that no triangle covers more than 33^3 cells, however
    stretched a diverging step makes it).
    """
    total = 0.0
    largest = 0.0
    count = 0
    for t in range(triangles.shape[0]):
        for d in range(3):
            lo = math.inf
            hi = -math.inf
            for corner in range(3):
                i = triangles[t, corner]
                lo = min(lo, x0[i, d], x1[i, d])
                hi = max(hi, x0[i, d], x1[i, d])
            boxes[t, d] = lo - pad
            boxes[t, 3 + d] = hi + pad
        if not _near_other_body(boxes[t, 0], boxes[t, 1], boxes[t, 2], boxes[t, 3], boxes[t, 4],
                                boxes[t, 5], triangle_body[t], body_boxes, 0.0):
            continue
        near[count] = t
        count += 1
        extent = max(boxes[t, 3] - boxes[t, 0], boxes[t, 4] - boxes[t, 1], boxes[t, 5] - boxes[t, 2])
        total += extent
        largest = max(largest, extent)
    return count, max(total / max(count, 1), largest / 32.0)


@njit(inline="always")
def _cells(boxes, t, inv_cell):
    return (int(math.floor(boxes[t, 0] * inv_cell)), int(math.floor(boxes[t, 1] * inv_cell)),
            int(math.floor(boxes[t, 2] * inv_cell)), int(math.floor(boxes[t, 3] * inv_cell)),
            int(math.floor(boxes[t, 4] * inv_cell)), int(math.floor(boxes[t, 5] * inv_cell)))


@njit(cache=True, nogil=True)
def _build_grid(boxes, near, count, inv_cell, starts, items):
    """Counting sort of the triangles ``near[:count]`` into the hashed cells their boxes overlap.

    Uses a power-of-two table of about twice as many buckets as entries (a prefix of
    ``starts``): bucket h holds items[starts[h]:starts[h + 1]].  Returns (entries, mask), or
    entries < 0 (minus the entries needed) if ``items`` is too small: nothing is written then.
    """
    entries = 0
    for q in range(count):
        i0, j0, k0, i1, j1, k1 = _cells(boxes, near[q], inv_cell)
        entries += (i1 - i0 + 1) * (j1 - j0 + 1) * (k1 - k0 + 1)
    if entries > items.shape[0]:
        return -entries, 0
    buckets = 16
    while buckets < 2 * entries and 2 * buckets < starts.shape[0]:
        buckets *= 2
    mask = buckets - 1
    starts[:buckets + 1] = 0
    for q in range(count):
        i0, j0, k0, i1, j1, k1 = _cells(boxes, near[q], inv_cell)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for k in range(k0, k1 + 1):
                    starts[_hash(i, j, k, mask) + 1] += 1
    for h in range(1, buckets + 1):
        starts[h] += starts[h - 1]
    # fill each bucket from its end down: starts[h + 1] ends as bucket h's start
    for q in range(count):
        t = near[q]
        i0, j0, k0, i1, j1, k1 = _cells(boxes, t, inv_cell)
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for k in range(k0, k1 + 1):
                    h = _hash(i, j, k, mask) + 1
                    starts[h] -= 1
                    items[starts[h]] = t
    for h in range(buckets):
        starts[h] = starts[h + 1]
    starts[buckets] = entries
    return entries, mask


@njit(cache=True, nogil=True)
def _query(x0, x1, points, point_body, triangle_body, body_boxes, pad, boxes, inv_cell, mask,
           starts, items, out_points, out_triangles):
    """The pairs of a point and a triangle of another body whose boxes overlap.

    Returns their number, or minus it if the output buffers are too small (then only the
    count is right and the caller grows them and calls again).
    """
    count = 0
    capacity = out_points.shape[0]
    for q in range(points.shape[0]):
        p = points[q]
        body = point_body[q]
        lx = min(x0[p, 0], x1[p, 0])
        ly = min(x0[p, 1], x1[p, 1])
        lz = min(x0[p, 2], x1[p, 2])
        hx = max(x0[p, 0], x1[p, 0])
        hy = max(x0[p, 1], x1[p, 1])
        hz = max(x0[p, 2], x1[p, 2])
        if not _near_other_body(lx, ly, lz, hx, hy, hz, body, body_boxes, pad):
            continue
        i0 = int(math.floor(lx * inv_cell))
        j0 = int(math.floor(ly * inv_cell))
        k0 = int(math.floor(lz * inv_cell))
        i1 = int(math.floor(hx * inv_cell))
        j1 = int(math.floor(hy * inv_cell))
        k1 = int(math.floor(hz * inv_cell))
        for i in range(i0, i1 + 1):
            for j in range(j0, j1 + 1):
                for k in range(k0, k1 + 1):
                    h = _hash(i, j, k, mask)
                    for e in range(starts[h], starts[h + 1]):
                        t = items[e]
                        if triangle_body[t] == body:
                            continue
                        if (boxes[t, 0] > hx or boxes[t, 3] < lx or boxes[t, 1] > hy
                                or boxes[t, 4] < ly or boxes[t, 2] > hz or boxes[t, 5] < lz):
                            continue
                        # report the pair only in the cell of the intersection's lower corner
                        # (also drops the triangles of other cells that share this hash bucket)
                        if (int(math.floor(max(lx, boxes[t, 0]) * inv_cell)) != i
                                or int(math.floor(max(ly, boxes[t, 1]) * inv_cell)) != j
                                or int(math.floor(max(lz, boxes[t, 2]) * inv_cell)) != k):
                            continue
                        if count < capacity:
                            out_points[count] = p
                            out_triangles[count] = t
                        count += 1
    if count > capacity:
        return -count
    return count


class BodyBroadPhase:
    """Candidate (boundary particle, surface triangle) pairs between different bodies of ``model``.

    Reads ``model.boundary_particles`` (B,), ``model.surface_triangles`` (T, 3),
    ``model.triangle_body`` (T,) and ``model.body`` (N,), all global particle indices.
    Buffers are allocated here, once; ``candidates`` allocates nothing unless a step needs
    more room than any before it.
    """

    def __init__(self, model):
        self.points = np.ascontiguousarray(model.boundary_particles, dtype=np.int64)
        self.triangles = np.ascontiguousarray(model.surface_triangles, dtype=np.int64).reshape(-1, 3)
        self.point_body = np.ascontiguousarray(np.asarray(model.body)[self.points], dtype=np.int64)
        self.triangle_body = np.ascontiguousarray(model.triangle_body, dtype=np.int64)
        n_triangles = self.triangles.shape[0]
        n_bodies = int(max(self.point_body.max(initial=-1), self.triangle_body.max(initial=-1))) + 1
        self._body_boxes = np.zeros((max(n_bodies, 1), 6))
        self._boxes = np.zeros((n_triangles, 6))
        self._near = np.zeros(n_triangles, dtype=np.int64)
        # at most about two buckets per triangle-cell entry (a triangle covers ~8 cells)
        self._starts = np.zeros(_next_power_of_two(16 * max(n_triangles, 1)) + 1, dtype=np.int64)
        self._items = np.zeros(8 * max(n_triangles, 1), dtype=np.int64)
        self._out_points = np.zeros(4 * max(self.points.size, 1), dtype=np.int64)
        self._out_triangles = np.zeros_like(self._out_points)
        #: m, the grid's cell size at the last call (for diagnostics and the bench)
        self.cell_size = 0.0

    def candidates(self, x0: np.ndarray, x1: np.ndarray, pad: float):
        """(points, triangles): int64 arrays of equal length K, the candidate pairs.

        x0, x1: (N, 3) m, positions at the start and the end of the step; pad: m, how close
        two swept boxes must come to make a pair (the contact tolerance).  ``points[k]`` is a
        global particle index, ``triangles[k]`` a row of ``model.surface_triangles``, and the
        two belong to different bodies.  Each pair appears once, in no particular order.  The
        arrays are views of buffers that the next call overwrites: copy them to keep them.
        """
        if self.triangles.shape[0] == 0 or self.points.size == 0:
            return self._out_points[:0], self._out_triangles[:0]
        x0 = np.ascontiguousarray(x0, dtype=float)
        x1 = np.ascontiguousarray(x1, dtype=float)
        pad = float(pad)
        if not pad >= 0.0:
            raise ValueError(f"pad: must be >= 0 m (got {pad})")
        # only what comes near another body's box enters the grid (a stack: the faces in
        # contact), so a step costs little more than these two passes when bodies are apart
        _body_boxes(x0, x1, self.points, self.point_body, self._body_boxes)
        near, cell = _triangle_boxes(x0, x1, self.triangles, self.triangle_body, self._body_boxes,
                                     pad, self._boxes, self._near)
        if near == 0:
            return self._out_points[:0], self._out_triangles[:0]
        if not (math.isfinite(cell) and cell > 0.0):
            raise ValueError("positions: must be finite for the body-contact broad phase")
        self.cell_size = cell
        inv_cell = 1.0 / cell
        entries, mask = _build_grid(self._boxes, self._near, near, inv_cell, self._starts,
                                    self._items)
        if entries < 0:
            self._items = np.zeros(2 * -entries, dtype=np.int64)
            self._starts = np.zeros(_next_power_of_two(4 * -entries) + 1, dtype=np.int64)
            entries, mask = _build_grid(self._boxes, self._near, near, inv_cell, self._starts,
                                        self._items)
        args = (x0, x1, self.points, self.point_body, self.triangle_body, self._body_boxes, pad,
                self._boxes, inv_cell, mask, self._starts, self._items)
        count = _query(*args, self._out_points, self._out_triangles)
        if count < 0:
            self._out_points = np.zeros(2 * -count, dtype=np.int64)
            self._out_triangles = np.zeros_like(self._out_points)
            count = _query(*args, self._out_points, self._out_triangles)
        return self._out_points[:count], self._out_triangles[:count]
