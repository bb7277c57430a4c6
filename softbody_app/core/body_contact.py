"""Body-on-body contact for the explicit methods: impacts at the end of the step.

The same treatment as the collider impacts (``contact.resolve_contacts``), with the other
body's surface in place of the collider's: a particle p of one body that ends the
step inside another (the sign test at the closest point of that body's nearby surface
triangles, no band) is a contact with one of those triangles (the face of the closest
feature that faces p's own surface; ``body_contact_kernels._select``), resolved as in
Bridson, Fedkiw and Anderson (2002), "Robust treatment of collisions, contact and friction
for cloth animation":

* an impulse J shared by p and the triangle's vertices with the barycentric weights w of
  p's projection: +J on p, -w_i J on vertex i, so total linear momentum is kept exactly;
* normal: the relative normal velocity becomes non-approaching, and at least ``-e v0.n``
  when the approach at the START of the step, ``v0.n`` (relative, with the same weights),
  is faster than the restitution threshold: the rule of the collider impacts, so one step of
  gravity on a resting stack is never a bounce, and no band: contact starts at the surface;
* tangential: the impulse that stops the relative sliding, at most mu times the normal one
  (Coulomb);
* position: a move along n, shared with the inverse masses and weights, that puts p on the
  plane, and dt times each particle's tangential velocity change (no creep): both keep the
  centre of mass.

Contacts share particles (a point on a shared edge, a vertex of many faces), so the pairs are
swept in Gauss-Seidel passes inside one compiled loop until a pass moves no particle by more
than ``SLOP_FRACTION`` of the contact tolerance; the two contacts of a vertex near a vertex,
seen from both bodies, are solved together (a 2x2 complementarity problem).  The responses
move faces, so detection runs again after them, keeping the contacts found, until a round
finds no new one.  Per-pair constants: ``model.body_contact``.
The broad phase (``body_broadphase``) gives the candidates; the derivation and measurements
are in docs/contact.md ("Body on body").

These impacts see only where a point ends the step.  After them the swept passes
(``swept_contact``) follow every point and edge over the step and stop each entry into
another body, the rigid impact zones (``impact_zones``) take what the passes leave, and the
energy the moves added is taken back from the kinetic energy (``_keep_energy``), so contact
never adds energy; docs/contact.md ("Swept body contact").
"""
from __future__ import annotations

import numpy as np

from .body_broadphase import BodyBroadPhase
from .body_contact_kernels import resolve_pairs, vertex_normals
from .body_pair_reuse import ReusedPairs
from .impact_zones import merge, rigidify
from .swept_contact import (edge_sides, energy_change, largest_move, sweep,
                            take_out_kinetic_energy)

#: the passes stop when none moves a particle by more than this fraction of the tolerance,
#: velocity changes counted as dt times them (1 um at the default 1 cm; at 1 ms a relative
#: velocity of 1 mm/s).  Where a vertex meets a vertex, the faces of both bodies around it
#: give nearly parallel constraints, and alternating projections between two constraints at
#: an angle theta converge only as cos^2(theta) per pass: what is left after this criterion
#: is far below the tolerance and the next step's impacts take it up (momentum is exact at
#: every pass either way)
SLOP_FRACTION = 1e-4
#: a bound that a well-posed step never reaches (a stack settles in a few passes); reaching
#: it is reported by ``BodyContact.converged``
MAX_PASSES = 100
#: detection and response alternate until a round finds no new contact; as for the passes a
#: bound, which the tests' 50 m/s impacts stay well inside
MAX_ROUNDS = 10
#: m, the gap the swept passes leave in front of a surface after an impact: far below the
#: tolerance, and far above the rounding of the time of impact
GAP = 1e-5
#: swept passes (detect on the current end positions, answer every entry) before the
#: impact zones take over
MAX_SWEEPS = 8
#: the candidate pairs are listed again once a particle has moved this fraction of the
#: tolerance from where the last listing ended (``body_pair_reuse``)
REUSE_SLACK = 0.5
#: rounds of impact zones; after ``ROTATING_ZONE_ROUNDS`` the zones only translate, which
#: keeps their start configuration exactly
MAX_ZONE_ROUNDS = 40
ROTATING_ZONE_ROUNDS = 10


def has_several_bodies(model) -> bool:
    """Whether ``model`` has more than one body (only then is there body contact)."""
    return len(getattr(model, "bodies", ()) or ()) > 1


class BodyContact:
    """Body-on-body impacts of ``model`` (several bodies), with its buffers built once."""

    def __init__(self, model):
        self.model = model
        # every particle a contact point, not only the boundary ones: a 50 m/s impact crushes
        # the default cube (n = 10) and pushes interior particles through its own surface, one
        # 885 mm into the other cube with boundary points alone; interior particles lie a
        # spacing inside their surface, so they are candidates only where a body is crushed;
        # these impulses push a point out of ANOTHER body, so same-body pairs stay out
        self.broad_phase = BodyBroadPhase(model, points=np.arange(model.num_particles), self_contact=False)
        # the grids' pairs, listed with a wider pad and kept while the bodies move less than
        # half the tolerance (a resting stack: hundreds of steps)
        self._reused = ReusedPairs(self.broad_phase, REUSE_SLACK * self.parameters.tolerance)
        self.triangles = self.broad_phase.triangles
        self.inv_mass = 1.0 / np.asarray(model.mass, dtype=float)
        self._active = np.zeros(self.broad_phase.points.size * 4, dtype=np.int8)
        self._vertex = np.zeros(self._active.size, dtype=np.int64)
        self._partner = np.zeros(self._active.size, dtype=np.int64)
        self._closest = np.zeros((self._active.size, 6))
        self._normals = np.zeros((model.num_particles, 3))
        self._slot = np.full(model.num_particles, -1, dtype=np.int64)
        self.edges = np.ascontiguousarray(model.surface_edges, dtype=np.int64).reshape(-1, 2)
        self.edge_sides = edge_sides(self.triangles, self.edges, model.num_particles)
        self.mass = np.asarray(model.mass, dtype=float)
        self._parent = np.arange(model.num_particles, dtype=np.int64)
        self._in_zone = np.zeros(model.num_particles, dtype=bool)
        self._members = np.zeros(model.num_particles, dtype=np.int64)
        self._zone_sums = np.zeros((model.num_particles, 23))
        self._hits = np.zeros((256, 4), dtype=np.int64)
        self._no_pins = np.zeros(model.num_particles, dtype=bool)
        self._x_listed = np.zeros((model.num_particles, 3))
        self._x_before = np.zeros((model.num_particles, 3))
        self._v_before = np.zeros((model.num_particles, 3))
        self._changed = np.zeros(model.num_particles, dtype=bool)
        # the serial of the swept pass that last moved each particle (``swept_contact.sweep``)
        self._moved_in = np.full(model.num_particles, -1, dtype=np.int64)
        self._serial = 0
        #: J, the kinetic energy the last step's contact gave back for the work of its moves
        self.work_removed = 0.0
        self._pairs = None
        #: the last step's swept passes, entries answered, and particles in impact zones
        self.sweeps = 0
        self.entries = 0
        self.zone_particles = 0
        #: the last step's counts: candidate pairs, contacts, passes, largest move of the last pass (m)
        self.candidates = 0
        self.contacts = 0
        self.passes = 0
        self.residual = 0.0

    @property
    def parameters(self):
        """The per-pair constants: ``model.body_contact`` (restitution, friction, tolerance, threshold)."""
        return getattr(self.model, "body_contact", None) or self.model.contact

    @property
    def converged(self) -> bool:
        """Whether the last step's passes met the criterion (a move below the slop)."""
        return self.residual <= SLOP_FRACTION * self.parameters.tolerance

    def resolve(self, x0, v0, x, v, dt: float, pinned=None) -> int:
        """Impacts between bodies, in place on the end-of-step ``x`` (m) and ``v`` (m/s).

        x0, v0: the step's start; dt: the step (s); pinned: (N,) bool or None, particles of
        infinite mass (the user's pins).  Returns the number of contacts.
        """
        c = self.parameters
        inv_mass = self.inv_mass
        if pinned is not None and pinned.any():
            inv_mass = np.where(pinned, 0.0, inv_mass)
        np.copyto(self._x_before, x)
        np.copyto(self._v_before, v)
        # the swept passes reuse these candidates while the ends have moved little
        self._pairs = self._reused.pairs(x0, x, c.tolerance)
        points, triangles = self._pairs[0], self._pairs[1]
        np.copyto(self._x_listed, x)
        self.candidates = points.size
        if points.size > self._active.size:
            self._active = np.zeros(2 * points.size, dtype=np.int8)
            self._vertex = np.zeros(self._active.size, dtype=np.int64)
            self._partner = np.zeros(self._active.size, dtype=np.int64)
            self._closest = np.zeros((self._active.size, 6))
        if points.size == 0:
            self.contacts, self.passes, self.residual = 0, 0, 0.0
        else:
            vertex_normals(x, self.triangles, self._reused.near_triangles, self._normals)
            self.contacts, self.passes, self.residual = resolve_pairs(
                x0, v0, x, v, inv_mass, points, triangles, self.triangles,
                self.broad_phase.triangle_body, self._active, self._vertex, self._partner,
                self._slot, self._closest, self._normals,
                c.restitution, c.friction, c.restitution_threshold, c.tolerance, dt,
                SLOP_FRACTION * c.tolerance, MAX_PASSES, MAX_ROUNDS)
        self._sweep(x0, v0, x, v, dt, inv_mass, pinned)
        if self.contacts + self.entries > 0:
            self._keep_energy(x, v, pinned)
        return self.contacts + self.entries

    def _keep_energy(self, x, v, pinned) -> None:
        """Contact never adds energy: what moving the ends added (stopping a trajectory at an
        impact compresses the springs behind the stopped particle) is taken from the kinetic
        energy of the particles the contact changed, about their mean velocity (momentum
        kept), and where theirs is not enough, of the whole bodies they belong to."""
        m = self.model
        excess = energy_change(self._x_before, self._v_before, x, v, self.mass,
                               np.asarray(m.gravity, dtype=float), m.spring_ends, m.rest_length,
                               m.spring_stiffness, self._changed)
        self.work_removed = 0.0
        if not excess > 0.0:
            return
        chosen = self._changed if pinned is None else self._changed & ~pinned
        self.work_removed = take_out_kinetic_energy(v, self.mass, chosen, excess)
        if self.work_removed < excess:
            body = np.asarray(m.body)
            chosen = np.isin(body, np.unique(body[self._changed]))
            if pinned is not None:
                chosen &= ~pinned
            self.work_removed += take_out_kinetic_energy(v, self.mass, chosen,
                                                         excess - self.work_removed)

    def _detect(self, x0, v0, x, v, dt, inv_mass, record, since=-1):
        """One swept pass over x0 -> x (``swept_contact.sweep``); returns the entries found.

        The candidates listed with the tolerance as pad hold every pair within ``GAP`` as
        long as no end has moved by more than half the difference since: only then are they
        listed again.  since: the serial of the previous pass of the step, whose unmoved pairs
        need no second test (-1, or a new listing: every pair is tested).
        """
        c = self.parameters
        if 2.0 * largest_move(x, self._x_listed) > c.tolerance - GAP:
            self._pairs = self._reused.pairs(x0, x, c.tolerance)
            np.copyto(self._x_listed, x)
            since = -1
        points, triangles, first, second = self._pairs
        self._serial += 1
        return sweep(x0, v0, x, v, inv_mass, points, triangles, self.triangles, first, second,
                     self.edges, self.edge_sides, c.restitution, c.friction,
                     c.restitution_threshold, dt, GAP, record, self._hits, self._moved_in,
                     self._serial, since)

    def _sweep(self, x0, v0, x, v, dt, inv_mass, pinned):
        """No particle or edge crosses another body's surface over the step x0 -> x.

        Swept passes answer the entries (an impulse each, Gauss-Seidel), detecting again on
        the new end positions, until a pass finds none; where ``MAX_SWEEPS`` do not get
        there, the colliding particles move as rigid impact zones (``impact_zones``).
        """
        self.entries = 0
        self.zone_particles = 0
        since = -1  # the first pass of a step tests every pair
        for sweeps in range(1, MAX_SWEEPS + 1):
            found = self._detect(x0, v0, x, v, dt, inv_mass, False, since)
            since = self._serial
            self.entries += found
            if found == 0:
                self.sweeps = sweeps
                return
        self.sweeps = MAX_SWEEPS
        pinned = self._no_pins if pinned is None else pinned
        members = 0
        for round_ in range(MAX_ZONE_ROUNDS):
            found = self._detect(x0, v0, x, v, dt, inv_mass, True)
            if found == 0:
                break
            if found > self._hits.shape[0]:
                self._hits = np.zeros((2 * found, 4), dtype=np.int64)
                found = self._detect(x0, v0, x, v, dt, inv_mass, True)
            members = merge(self._parent, self._in_zone, self._members, members, self._hits,
                            found)
            rigidify(x0, x, v, self.mass, pinned, self._parent, self._members, members, dt,
                     round_ < ROTATING_ZONE_ROUNDS, self._zone_sums)
        self.zone_particles = members
        # the forest back to singletons for the next step (only the members were touched)
        touched = self._members[:members]
        self._parent[touched] = touched
        self._in_zone[touched] = False
