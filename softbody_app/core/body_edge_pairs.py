"""Candidate (edge, edge) pairs of different bodies, for when the broad phase has none.

``edge_candidates(x0, x1, pad)`` of ``EdgePairs`` has the meaning of
``BodyBroadPhase.edge_candidates``: the pairs of surface edges of different bodies whose
swept boxes over x0 -> x1 come within ``pad`` (m).  Only the edges whose box meets another
body's box are compared, all against all: bodies touch over a small part of their surface,
so these are few.  ``model.surface_edges`` and ``model.edge_body`` are used where the
model has them, else derived from ``model.surface_triangles`` here.
"""
from __future__ import annotations

import math

import numpy as np
from numba import njit


def surface_edges_of(model):
    """((E, 2) int64 unique edges of the surface triangles, sorted low-high; (E,) int64 body)."""
    edges = getattr(model, "surface_edges", None)
    body = getattr(model, "edge_body", None)
    if edges is not None and body is not None:
        return np.ascontiguousarray(edges, dtype=np.int64), np.ascontiguousarray(body, dtype=np.int64)
    triangles = np.asarray(model.surface_triangles, dtype=np.int64).reshape(-1, 3)
    ends = np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    ends.sort(axis=1)
    edges = np.unique(ends, axis=0)
    body = np.asarray(model.body, dtype=np.int64)[edges[:, 0]]
    return np.ascontiguousarray(edges), np.ascontiguousarray(body)


@njit(cache=True, nogil=True)
def _edge_boxes(x0, x1, edges, edge_body, pad, boxes, body_boxes, near):
    body_boxes[:, :3] = math.inf
    body_boxes[:, 3:] = -math.inf
    for e in range(edges.shape[0]):
        p = edges[e, 0]
        q = edges[e, 1]
        b = edge_body[e]
        for d in range(3):
            lo = min(x0[p, d], x1[p, d], x0[q, d], x1[q, d]) - pad
            hi = max(x0[p, d], x1[p, d], x0[q, d], x1[q, d]) + pad
            boxes[e, d] = lo
            boxes[e, 3 + d] = hi
            body_boxes[b, d] = min(body_boxes[b, d], lo)
            body_boxes[b, 3 + d] = max(body_boxes[b, 3 + d], hi)
    count = 0
    for e in range(edges.shape[0]):
        own = edge_body[e]
        for b in range(body_boxes.shape[0]):
            if b == own:
                continue
            if (boxes[e, 0] <= body_boxes[b, 3] and boxes[e, 3] >= body_boxes[b, 0]
                    and boxes[e, 1] <= body_boxes[b, 4] and boxes[e, 4] >= body_boxes[b, 1]
                    and boxes[e, 2] <= body_boxes[b, 5] and boxes[e, 5] >= body_boxes[b, 2]):
                near[count] = e
                count += 1
                break
    return count


@njit(cache=True, nogil=True)
def _pairs(boxes, edge_body, near, count, first, second):
    found = 0
    capacity = first.shape[0]
    for i in range(count):
        e = near[i]
        for j in range(i + 1, count):
            f = near[j]
            if edge_body[e] == edge_body[f]:
                continue
            if (boxes[e, 0] > boxes[f, 3] or boxes[f, 0] > boxes[e, 3]
                    or boxes[e, 1] > boxes[f, 4] or boxes[f, 1] > boxes[e, 4]
                    or boxes[e, 2] > boxes[f, 5] or boxes[f, 2] > boxes[e, 5]):
                continue
            if found < capacity:
                first[found] = e
                second[found] = f
            found += 1
    return found


class EdgePairs:
    """Edge-edge candidates of ``model`` between bodies, buffers built once (grown rarely)."""

    def __init__(self, model):
        self.edges, self.edge_body = surface_edges_of(model)
        count = self.edges.shape[0]
        self._boxes = np.zeros((count, 6))
        self._body_boxes = np.zeros((int(self.edge_body.max(initial=0)) + 1, 6))
        self._near = np.zeros(count, dtype=np.int64)
        self._first = np.zeros(4 * max(count, 1), dtype=np.int64)
        self._second = np.zeros_like(self._first)

    def edge_candidates(self, x0, x1, pad: float):
        """(first, second): int64 edge indices into ``edges``, each pair once (views)."""
        if self.edges.shape[0] == 0:
            return self._first[:0], self._second[:0]
        near = _edge_boxes(x0, x1, self.edges, self.edge_body, float(pad), self._boxes,
                           self._body_boxes, self._near)
        found = _pairs(self._boxes, self.edge_body, self._near, near, self._first, self._second)
        if found > self._first.shape[0]:
            self._first = np.zeros(2 * found, dtype=np.int64)
            self._second = np.zeros_like(self._first)
            found = _pairs(self._boxes, self.edge_body, self._near, near, self._first,
                           self._second)
        return self._first[:found], self._second[:found]
