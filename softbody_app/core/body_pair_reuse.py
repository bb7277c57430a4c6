"""Candidate pairs of body contact listed once and reused over many steps.

``ReusedPairs(broad_phase, slack)`` answers the questions of ``BodyBroadPhase.candidates``
and ``edge_candidates`` (the pairs whose swept boxes over x0 -> x1 come within ``pad``)
exactly, without building the hashed grids each time: the grids are queried with the pad
widened by ``2.5 slack`` and the answer kept, and as long as every particle's start and end
positions stay within ``slack`` (m, along each axis) of where the listing's ended, every
pair the narrow question asks for is among the kept ones (each box has grown by at most
``slack`` on every side).  Each call then only recomputes the swept boxes of the features
the listing found near another body and keeps the pairs that pass the same tests the grid
query applies: the same pairs as a fresh query, in the listing's grid order (each point's
pairs, and each edge's, consecutive and in the order of the cells that met them, as a
fresh query gives them).  A resting stack moves micrometres a step, so the grids are built
every few dozen to hundreds of steps instead of twice a step; a step that moves more than
``FAST_STEP`` of the slack (a body in flight, an impact) gets an exact listing, which is a
fresh query.
"""
from __future__ import annotations

import numpy as np
from numba import njit

from .body_broadphase import _body_boxes, _near_other_body
from .swept_contact import largest_move

#: the listing's pad over the asked one, in units of the slack: twice covers both boxes of
#: a pair growing by the slack; the half to spare covers rounding of the boxes' bounds
WIDENING = 2.5
#: a step whose largest move exceeds this fraction of the slack gets an exact listing, not a
#: wide one: such motion would leave a wide listing within four steps, and its wider pad
#: costs more than a fresh query
FAST_STEP = 0.25


@njit(cache=True, nogil=True)
def _keep_point_pairs(x0, x1, points, triangles, count, point_body, body_boxes, pad, boxes,
                      near_mark, serial, out_points, out_triangles):
    """The listed (point, triangle) pairs ``points[:count]``, ``triangles[:count]`` that the
    grid query (``body_broadphase._query``, without self-contact) returns for x0 -> x1: the
    point's box within ``pad`` of another body's, the triangle near another body
    (near_mark[t] == serial) and its padded box ``boxes[t]`` overlapping the point's box."""
    kept = 0
    last = -1
    near_point = False
    for k in range(count):
        p = points[k]
        t = triangles[k]
        lx = min(x0[p, 0], x1[p, 0])
        ly = min(x0[p, 1], x1[p, 1])
        lz = min(x0[p, 2], x1[p, 2])
        hx = max(x0[p, 0], x1[p, 0])
        hy = max(x0[p, 1], x1[p, 1])
        hz = max(x0[p, 2], x1[p, 2])
        if p != last:
            last = p
            near_point = _near_other_body(lx, ly, lz, hx, hy, hz, point_body[p], body_boxes, pad)
        if not near_point or near_mark[t] != serial:
            continue
        if (boxes[t, 0] > hx or boxes[t, 3] < lx or boxes[t, 1] > hy
                or boxes[t, 4] < ly or boxes[t, 2] > hz or boxes[t, 5] < lz):
            continue
        out_points[kept] = p
        out_triangles[kept] = t
        kept += 1
    return kept


@njit(cache=True, nogil=True)
def _keep_edge_pairs(x0, x1, edges, first, second, count, boxes, near_mark, serial, out_first,
                     out_second):
    """The listed (edge, edge) pairs that ``body_broadphase._edge_query`` returns for
    x0 -> x1: both edges near another body and e's own box overlapping f's padded one."""
    kept = 0
    for k in range(count):
        e = first[k]
        f = second[k]
        if near_mark[e] != serial or near_mark[f] != serial:
            continue
        a = edges[e, 0]
        b = edges[e, 1]
        lx = min(x0[a, 0], x1[a, 0], x0[b, 0], x1[b, 0])
        ly = min(x0[a, 1], x1[a, 1], x0[b, 1], x1[b, 1])
        lz = min(x0[a, 2], x1[a, 2], x0[b, 2], x1[b, 2])
        hx = max(x0[a, 0], x1[a, 0], x0[b, 0], x1[b, 0])
        hy = max(x0[a, 1], x1[a, 1], x0[b, 1], x1[b, 1])
        hz = max(x0[a, 2], x1[a, 2], x0[b, 2], x1[b, 2])
        if (boxes[f, 0] > hx or boxes[f, 3] < lx or boxes[f, 1] > hy
                or boxes[f, 4] < ly or boxes[f, 2] > hz or boxes[f, 5] < lz):
            continue
        out_first[kept] = e
        out_second[kept] = f
        kept += 1
    return kept


@njit(cache=True, nogil=True)
def _near_boxes(x0, x1, corners, listed, count, owner, body_boxes, pad, boxes, near, near_mark,
                serial):
    """``body_broadphase._triangle_boxes`` (``_edge_boxes`` for two corners) over the
    features ``listed[:count]`` only, the same expressions: boxes[f] padded by ``pad``,
    near[:n] the listed features near another body, in the listed order, marked
    near_mark[f] = serial.  Returns n."""
    n = 0
    two = corners.shape[1] == 2
    for q in range(count):
        t = listed[q]
        a = corners[t, 0]
        b = corners[t, 1]
        if two:
            lx = min(x0[a, 0], x1[a, 0], x0[b, 0], x1[b, 0]) - pad
            ly = min(x0[a, 1], x1[a, 1], x0[b, 1], x1[b, 1]) - pad
            lz = min(x0[a, 2], x1[a, 2], x0[b, 2], x1[b, 2]) - pad
            hx = max(x0[a, 0], x1[a, 0], x0[b, 0], x1[b, 0]) + pad
            hy = max(x0[a, 1], x1[a, 1], x0[b, 1], x1[b, 1]) + pad
            hz = max(x0[a, 2], x1[a, 2], x0[b, 2], x1[b, 2]) + pad
        else:
            c = corners[t, 2]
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
        if not _near_other_body(lx, ly, lz, hx, hy, hz, owner[t], body_boxes, 0.0):
            continue
        near[n] = t
        near_mark[t] = serial
        n += 1
    return n


class ReusedPairs:
    """The candidate pairs of ``broad_phase`` (a ``BodyBroadPhase`` without self-contact),
    from a listing with a wider pad that is kept while no particle moves by more than
    ``slack`` (m) from where it ended."""

    def __init__(self, broad_phase, slack: float):
        if broad_phase.self_contact:
            raise ValueError("self_contact: the reused pairs cover pairs of two bodies only")
        if np.any(np.diff(broad_phase.points) <= 0):
            raise ValueError("points: the reused pairs need the contact points in increasing order")
        self.broad_phase = broad_phase
        self.slack = float(slack)
        n = int(broad_phase.point_body.size)
        self._x_listed = None
        self._pad_listed = -1.0
        self._slack_listed = 0.0
        bp = broad_phase
        self._point_body_of = np.full(int(bp.points.max(initial=-1)) + 1, -1, dtype=np.int64)
        self._point_body_of[bp.points] = bp.point_body
        self._listed = (np.zeros(0, dtype=np.int64),) * 4
        self._out = [np.zeros(4 * max(n, 1), dtype=np.int64) for _ in range(2)]
        self._edge_out = [np.zeros(2 * max(bp.edges.shape[0], 1), dtype=np.int64)
                          for _ in range(2)]
        self._triangle_mark = np.full(bp.triangles.shape[0], -1, dtype=np.int64)
        self._edge_mark = np.full(bp.edges.shape[0], -1, dtype=np.int64)
        self._serial = 0
        self._near_count = 0
        #: grid listings made (for the tests and the bench)
        self.listings = 0

    @property
    def near_triangles(self) -> np.ndarray:
        """The triangles near another body at the last call, as ``BodyBroadPhase``'s."""
        return self.broad_phase._near[:self._near_count]

    def _list(self, x0, x1, pad):
        # a fast step would outrun a wide listing in a few steps: then list exactly what is
        # asked (kept only for the same positions)
        self._slack_listed = self.slack if largest_move(x0, x1) <= FAST_STEP * self.slack else 0.0
        wide = pad + WIDENING * self._slack_listed
        points, triangles = self.broad_phase.candidates(x0, x1, wide)
        first, second = self.broad_phase.edge_candidates(x0, x1, wide)
        self._listed = (points.copy(), triangles.copy(), first.copy(), second.copy())
        # what is near another body now is among what was near with the wider pad
        bp = self.broad_phase
        self._near_listed = bp._near[:bp._near_count].copy()
        self._edge_near_listed = np.unique(np.concatenate([first, second]))
        self._x_listed = np.array(x1, dtype=float)
        self._pad_listed = pad
        self.listings += 1
        for buffers, size in ((self._out, points.size), (self._edge_out, first.size)):
            if buffers[0].size < size:
                buffers[:] = [np.zeros(2 * size, dtype=np.int64) for _ in range(2)]

    def pairs(self, x0: np.ndarray, x1: np.ndarray, pad: float):
        """(points, triangles, first, second): the pairs of ``broad_phase.candidates(x0, x1,
        pad)`` and ``edge_candidates(x0, x1, pad)``, as views of buffers the next call
        overwrites."""
        bp = self.broad_phase
        x0, x1, pad = bp._check(x0, x1, pad)
        if (self._x_listed is None or pad != self._pad_listed
                or max(largest_move(x0, self._x_listed), largest_move(x1, self._x_listed))
                > self._slack_listed):
            self._list(x0, x1, pad)
        self._serial += 1
        serial = self._serial
        points, triangles, first, second = self._listed
        # the boxes and "near another body" exactly as a fresh query computes them, for the
        # features the listing found near (the others are not, by the same bound)
        _body_boxes(x0, x1, bp.points, bp.point_body, bp._body_boxes)
        near = _near_boxes(x0, x1, bp.triangles, self._near_listed, self._near_listed.size,
                           bp.triangle_body, bp._body_boxes, pad, bp._boxes, bp._near,
                           self._triangle_mark, serial)
        self._near_count = near
        kept = _keep_point_pairs(x0, x1, points, triangles, points.size, self._point_body_of,
                                 bp._body_boxes, pad, bp._boxes, self._triangle_mark, serial,
                                 *self._out)
        edge_kept = 0
        if bp.edges.shape[0] >= 2:
            _body_boxes(x0, x1, bp._edge_vertices, bp._edge_vertex_body, bp._edge_body_boxes)
            edge_near = _near_boxes(x0, x1, bp.edges, self._edge_near_listed,
                                    self._edge_near_listed.size, bp.edge_body,
                                    bp._edge_body_boxes, pad, bp._edge_boxes, bp._edge_near,
                                    self._edge_mark, serial)
            if edge_near >= 2:
                edge_kept = _keep_edge_pairs(x0, x1, bp.edges, first, second, first.size,
                                             bp._edge_boxes, self._edge_mark, serial,
                                             *self._edge_out)
        if near == 0:
            kept = 0
        return (self._out[0][:kept], self._out[1][:kept], self._edge_out[0][:edge_kept],
                self._edge_out[1][:edge_kept])


def fresh_pairs(broad_phase, x0, x1, pad):
    """The four arrays of a fresh grid query, each kind sorted (to compare sets)."""
    points, triangles = broad_phase.candidates(x0, x1, pad)
    order = np.lexsort((triangles, points))
    points, triangles = points[order].copy(), triangles[order].copy()
    first, second = broad_phase.edge_candidates(x0, x1, pad)
    order = np.lexsort((second, first))
    return points, triangles, first[order].copy(), second[order].copy()

