"""Broad phase of body contact: candidate (point, triangle) and (edge, edge) pairs.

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
visits the cells it overlaps.  A pair that shares several cells (or whose cells share a
hash bucket) is reported once: each query stamps the boxes it has met.  The cell is the mean
largest extent of the triangles' padded boxes (so a triangle covers about 2^3 cells),
recomputed each step so that a fast or stretched step still gets a sensible grid.  The
buffers are allocated once per model and grown (rarely, by doubling) when a step needs more.
The cost is linear in the boundary particles and triangles, not their product.

``edge_candidates(x0, x1, pad)`` does the same for the surface edges (``model.surface_edges``)
with a grid of their own: pairs of edges of different bodies whose swept boxes come within
``pad``, each unordered pair once (the lower edge index queries the higher).

Self-contact (``model.self_contact``, the scene's ``[body_contact] self_contact``): a body's
surface also meets its own non-adjacent parts, so every triangle and edge enters the grids,
and same-body pairs are kept where the point is not a vertex of the triangle, or the two
edges share no vertex (a pair that shares one is at distance zero at rest, always).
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
    """Whether the box (lx, ly, lz)-(hx, hy, hz) comes within ``pad`` of a body other than
    ``own`` (own < 0: of any body, self-contact)."""
    for b in range(body_boxes.shape[0]):
        if b == own:
            continue
        if (lx <= body_boxes[b, 3] + pad and hx >= body_boxes[b, 0] - pad
                and ly <= body_boxes[b, 4] + pad and hy >= body_boxes[b, 1] - pad
                and lz <= body_boxes[b, 5] + pad and hz >= body_boxes[b, 2] - pad):
            return True
    return False


@njit(cache=True, nogil=True)
def _triangle_boxes(x0, x1, triangles, triangle_body, body_boxes, pad, boxes, near, self_contact):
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
        a = triangles[t, 0]
        b = triangles[t, 1]
        c = triangles[t, 2]
        # unrolled: a loop over the corners and axes cost twice as much (31 us for 1944
        # triangles, more than the rest of the broad phase)
        lx = min(x0[a, 0], x1[a, 0], x0[b, 0], x1[b, 0], x0[c, 0], x1[c, 0]) - pad
        ly = min(x0[a, 1], x1[a, 1], x0[b, 1], x1[b, 1], x0[c, 1], x1[c, 1]) - pad
        lz = min(x0[a, 2], x1[a, 2], x0[b, 2], x1[b, 2], x0[c, 2], x1[c, 2]) - pad
        hx = max(x0[a, 0], x1[a, 0], x0[b, 0], x1[b, 0], x0[c, 0], x1[c, 0]) + pad
        hy = max(x0[a, 1], x1[a, 1], x0[b, 1], x1[b, 1], x0[c, 1], x1[c, 1]) + pad
        hz = max(x0[a, 2], x1[a, 2], x0[b, 2], x1[b, 2], x0[c, 2], x1[c, 2]) + pad
        boxes[t, 0] = lx
        boxes[t, 1] = ly
        boxes[t, 2] = lz
        boxes[t, 3] = hx
        boxes[t, 4] = hy
        boxes[t, 5] = hz
        own = -1 if self_contact else triangle_body[t]
        if not _near_other_body(lx, ly, lz, hx, hy, hz, own, body_boxes, 0.0):
            continue
        near[count] = t
        count += 1
        extent = max(hx - lx, hy - ly, hz - lz)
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
def _query(x0, x1, points, point_body, triangles, triangle_body, body_boxes, pad, boxes, inv_cell,
           mask, starts, items, self_contact, seen, out_points, out_triangles):
    """The pairs of a point and a triangle of another body whose boxes overlap (with
    self_contact also of the point's own body, where it is not one of the triangle's vertices).

    Returns their number, or minus it if the output buffers are too small (then only the
    count is right and the caller grows them and calls again).
    """
    count = 0
    capacity = out_points.shape[0]
    seen[:] = -1  # seen[t] == q: triangle t met already by the q-th point
    for q in range(points.shape[0]):
        p = points[q]
        body = point_body[q]
        lx = min(x0[p, 0], x1[p, 0])
        ly = min(x0[p, 1], x1[p, 1])
        lz = min(x0[p, 2], x1[p, 2])
        hx = max(x0[p, 0], x1[p, 0])
        hy = max(x0[p, 1], x1[p, 1])
        hz = max(x0[p, 2], x1[p, 2])
        own = -1 if self_contact else body
        if not _near_other_body(lx, ly, lz, hx, hy, hz, own, body_boxes, pad):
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
                        if triangle_body[t] == body and (
                                not self_contact or triangles[t, 0] == p or triangles[t, 1] == p
                                or triangles[t, 2] == p):
                            continue
                        if (boxes[t, 0] > hx or boxes[t, 3] < lx or boxes[t, 1] > hy
                                or boxes[t, 4] < ly or boxes[t, 2] > hz or boxes[t, 5] < lz):
                            continue
                        # report the pair once: a box that covers several cells, or two of
                        # whose cells share a hash bucket, is met several times
                        if seen[t] == q:
                            continue
                        seen[t] = q
                        if count < capacity:
                            out_points[count] = p
                            out_triangles[count] = t
                        count += 1
    if count > capacity:
        return -count
    return count


@njit(cache=True, nogil=True)
def _edge_boxes(x0, x1, edges, edge_body, body_boxes, pad, boxes, near, self_contact):
    """Swept boxes of the edges padded by ``pad`` (boxes[e] = lo xyz, hi xyz); near[:count]
    lists the edges near another body (any body with self_contact).  Returns (count, cell)
    as ``_triangle_boxes``."""
    total = 0.0
    largest = 0.0
    count = 0
    for e in range(edges.shape[0]):
        a = edges[e, 0]
        b = edges[e, 1]
        lx = min(x0[a, 0], x1[a, 0], x0[b, 0], x1[b, 0]) - pad
        ly = min(x0[a, 1], x1[a, 1], x0[b, 1], x1[b, 1]) - pad
        lz = min(x0[a, 2], x1[a, 2], x0[b, 2], x1[b, 2]) - pad
        hx = max(x0[a, 0], x1[a, 0], x0[b, 0], x1[b, 0]) + pad
        hy = max(x0[a, 1], x1[a, 1], x0[b, 1], x1[b, 1]) + pad
        hz = max(x0[a, 2], x1[a, 2], x0[b, 2], x1[b, 2]) + pad
        boxes[e, 0] = lx
        boxes[e, 1] = ly
        boxes[e, 2] = lz
        boxes[e, 3] = hx
        boxes[e, 4] = hy
        boxes[e, 5] = hz
        own = -1 if self_contact else edge_body[e]
        if not _near_other_body(lx, ly, lz, hx, hy, hz, own, body_boxes, 0.0):
            continue
        near[count] = e
        count += 1
        extent = max(hx - lx, hy - ly, hz - lz)
        total += extent
        largest = max(largest, extent)
    return count, max(total / max(count, 1), largest / 32.0)


@njit(cache=True, nogil=True)
def _edge_query(x0, x1, edges, edge_body, boxes, near, n_near, inv_cell, mask, starts, items,
                self_contact, seen, out_first, out_second):
    """The pairs (e, f), e < f, of near edges whose boxes come within pad: of different
    bodies, or (self_contact) of one body sharing no vertex.  Returns their number, or minus
    it if the output buffers are too small (as ``_query``)."""
    count = 0
    capacity = out_first.shape[0]
    seen[:] = -1  # seen[f] == q: edge f met already by the q-th near edge
    for q in range(n_near):
        e = near[q]
        body = edge_body[e]
        a = edges[e, 0]
        b = edges[e, 1]
        # e's own box without the pad: within pad of f's padded box means overlapping it
        lx = min(x0[a, 0], x1[a, 0], x0[b, 0], x1[b, 0])
        ly = min(x0[a, 1], x1[a, 1], x0[b, 1], x1[b, 1])
        lz = min(x0[a, 2], x1[a, 2], x0[b, 2], x1[b, 2])
        hx = max(x0[a, 0], x1[a, 0], x0[b, 0], x1[b, 0])
        hy = max(x0[a, 1], x1[a, 1], x0[b, 1], x1[b, 1])
        hz = max(x0[a, 2], x1[a, 2], x0[b, 2], x1[b, 2])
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
                    for slot in range(starts[h], starts[h + 1]):
                        f = items[slot]
                        if f <= e:
                            continue
                        if edge_body[f] == body and (
                                not self_contact or edges[f, 0] == a or edges[f, 0] == b
                                or edges[f, 1] == a or edges[f, 1] == b):
                            continue
                        if (boxes[f, 0] > hx or boxes[f, 3] < lx or boxes[f, 1] > hy
                                or boxes[f, 4] < ly or boxes[f, 2] > hz or boxes[f, 5] < lz):
                            continue
                        if seen[f] == q:
                            continue
                        seen[f] = q
                        if count < capacity:
                            out_first[count] = e
                            out_second[count] = f
                        count += 1
    if count > capacity:
        return -count
    return count


class _Grid:
    """The hashed grid's two buffers for one kind of box, grown by doubling when needed."""

    def __init__(self, n_boxes):
        # at most about two buckets per box-cell entry (a box covers ~8 cells)
        self.starts = np.zeros(_next_power_of_two(16 * max(n_boxes, 1)) + 1, dtype=np.int64)
        self.items = np.zeros(8 * max(n_boxes, 1), dtype=np.int64)

    def build(self, boxes, near, count, inv_cell):
        """Fill the grid with the boxes near[:count]; returns the hash mask."""
        entries, mask = _build_grid(boxes, near, count, inv_cell, self.starts, self.items)
        if entries < 0:
            self.items = np.zeros(2 * -entries, dtype=np.int64)
            self.starts = np.zeros(_next_power_of_two(4 * -entries) + 1, dtype=np.int64)
            entries, mask = _build_grid(boxes, near, count, inv_cell, self.starts, self.items)
        return mask


class BodyBroadPhase:
    """Candidate (point, triangle) and (edge, edge) pairs between the bodies of ``model``.

    Reads ``model.boundary_particles`` (B,) (or takes ``points``, any global particle
    indices), ``model.surface_triangles`` (T, 3), ``model.triangle_body`` (T,),
    ``model.surface_edges`` (E, 2), ``model.edge_body`` (E,), ``model.body`` (N,), all global
    particle indices, and ``model.self_contact`` (``self_contact`` overrides it).
    Buffers are allocated here, once; ``candidates`` and ``edge_candidates`` allocate nothing
    unless a step needs more room than any before it.
    """

    def __init__(self, model, points=None, self_contact=None):
        # points: the contact points (global particle indices), by default the boundary
        # particles; the explicit methods pass every particle (``body_contact``)
        if points is None:
            points = model.boundary_particles
        if self_contact is None:
            self_contact = getattr(model, "self_contact", False)
        #: whether same-body pairs (sharing no vertex) are candidates too
        self.self_contact = bool(self_contact)
        self.points = np.ascontiguousarray(points, dtype=np.int64)
        self.triangles = np.ascontiguousarray(model.surface_triangles, dtype=np.int64).reshape(-1, 3)
        body = np.asarray(model.body)
        self.point_body = np.ascontiguousarray(body[self.points], dtype=np.int64)
        self.triangle_body = np.ascontiguousarray(model.triangle_body, dtype=np.int64)
        edges = getattr(model, "surface_edges", None)
        if edges is None:
            from .model import surface_edges_of

            edges = surface_edges_of(self.triangles)
        self.edges = np.ascontiguousarray(edges, dtype=np.int64).reshape(-1, 2)
        edge_body = getattr(model, "edge_body", None)
        if edge_body is None:
            edge_body = body[self.edges[:, 0]]
        self.edge_body = np.ascontiguousarray(edge_body, dtype=np.int64)
        self._edge_vertices = np.unique(self.edges)
        self._edge_vertex_body = np.ascontiguousarray(body[self._edge_vertices], dtype=np.int64)
        n_triangles = self.triangles.shape[0]
        n_edges = self.edges.shape[0]
        n_bodies = int(max(self.point_body.max(initial=-1), self.triangle_body.max(initial=-1),
                           self.edge_body.max(initial=-1))) + 1
        self._body_boxes = np.zeros((max(n_bodies, 1), 6))
        self._edge_body_boxes = np.zeros((max(n_bodies, 1), 6))
        self._boxes = np.zeros((n_triangles, 6))
        self._near = np.zeros(n_triangles, dtype=np.int64)
        self._seen = np.zeros(n_triangles, dtype=np.int64)
        self._grid = _Grid(n_triangles)
        self._out_points = np.zeros(4 * max(self.points.size, 1), dtype=np.int64)
        self._out_triangles = np.zeros_like(self._out_points)
        self._edge_boxes = np.zeros((n_edges, 6))
        self._edge_near = np.zeros(n_edges, dtype=np.int64)
        self._edge_seen = np.zeros(n_edges, dtype=np.int64)
        self._edge_grid = _Grid(n_edges)
        self._out_first = np.zeros(2 * max(n_edges, 1), dtype=np.int64)
        self._out_second = np.zeros_like(self._out_first)
        #: m, the grid's cell size at the last call (for diagnostics and the bench)
        self.cell_size = 0.0
        self._near_count = 0

    @property
    def near_triangles(self) -> np.ndarray:
        """The triangles near another body at the last call (int64 rows of surface_triangles).

        Every triangle at a candidate point is among them (its padded box holds the point).
        """
        return self._near[:self._near_count]

    @staticmethod
    def _check(x0, x1, pad):
        x0 = np.ascontiguousarray(x0, dtype=float)
        x1 = np.ascontiguousarray(x1, dtype=float)
        pad = float(pad)
        if not pad >= 0.0:
            raise ValueError(f"pad: must be >= 0 m (got {pad})")
        return x0, x1, pad

    def candidates(self, x0: np.ndarray, x1: np.ndarray, pad: float):
        """(points, triangles): int64 arrays of equal length K, the candidate pairs.

        x0, x1: (N, 3) m, positions at the start and the end of the step; pad: m, how close
        two swept boxes must come to make a pair (the contact tolerance).  ``points[k]`` is a
        global particle index, ``triangles[k]`` a row of ``model.surface_triangles``; the
        two belong to different bodies, or (self-contact) to one body of which the point is
        not a vertex of the triangle.  Each pair appears once; the pairs of one point are
        consecutive (the narrow phase picks among them).  The
        arrays are views of buffers that the next call overwrites: copy them to keep them.
        """
        self._near_count = 0
        if self.triangles.shape[0] == 0 or self.points.size == 0:
            return self._out_points[:0], self._out_triangles[:0]
        x0, x1, pad = self._check(x0, x1, pad)
        # only what comes near another body's box enters the grid (a stack: the faces in
        # contact), so a step costs little more than these two passes when bodies are apart
        _body_boxes(x0, x1, self.points, self.point_body, self._body_boxes)
        near, cell = _triangle_boxes(x0, x1, self.triangles, self.triangle_body, self._body_boxes,
                                     pad, self._boxes, self._near, self.self_contact)
        self._near_count = near
        if near == 0:
            return self._out_points[:0], self._out_triangles[:0]
        if not (math.isfinite(cell) and cell > 0.0):
            raise ValueError("positions: must be finite for the body-contact broad phase")
        self.cell_size = cell
        inv_cell = 1.0 / cell
        mask = self._grid.build(self._boxes, self._near, near, inv_cell)
        args = (x0, x1, self.points, self.point_body, self.triangles, self.triangle_body,
                self._body_boxes, pad, self._boxes, inv_cell, mask, self._grid.starts,
                self._grid.items, self.self_contact, self._seen)
        count = _query(*args, self._out_points, self._out_triangles)
        if count < 0:
            self._out_points = np.zeros(2 * -count, dtype=np.int64)
            self._out_triangles = np.zeros_like(self._out_points)
            count = _query(*args, self._out_points, self._out_triangles)
        return self._out_points[:count], self._out_triangles[:count]

    def edge_candidates(self, x0: np.ndarray, x1: np.ndarray, pad: float):
        """(first, second): int64 arrays of equal length K, candidate (edge, edge) pairs.

        Rows of ``model.surface_edges``, first[k] < second[k], of different bodies, or
        (self-contact) of one body sharing no vertex, whose swept boxes over x0 -> x1 (m)
        come within pad (m) of each other.  Each unordered pair once.  Views of buffers that
        the next call overwrites.
        """
        if self.edges.shape[0] < 2:
            return self._out_first[:0], self._out_second[:0]
        x0, x1, pad = self._check(x0, x1, pad)
        _body_boxes(x0, x1, self._edge_vertices, self._edge_vertex_body, self._edge_body_boxes)
        near, cell = _edge_boxes(x0, x1, self.edges, self.edge_body, self._edge_body_boxes, pad,
                                 self._edge_boxes, self._edge_near, self.self_contact)
        if near < 2:
            return self._out_first[:0], self._out_second[:0]
        if not (math.isfinite(cell) and cell > 0.0):
            raise ValueError("positions: must be finite for the body-contact broad phase")
        inv_cell = 1.0 / cell
        mask = self._edge_grid.build(self._edge_boxes, self._edge_near, near, inv_cell)
        args = (x0, x1, self.edges, self.edge_body, self._edge_boxes, self._edge_near, near, inv_cell,
                mask, self._edge_grid.starts, self._edge_grid.items, self.self_contact, self._edge_seen)
        count = _edge_query(*args, self._out_first, self._out_second)
        if count < 0:
            self._out_first = np.zeros(2 * -count, dtype=np.int64)
            self._out_second = np.zeros_like(self._out_first)
            count = _edge_query(*args, self._out_first, self._out_second)
        return self._out_first[:count], self._out_second[:count]
