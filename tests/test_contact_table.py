"""The body-contact table of the contact issue: every scene, every integrator at its default dt,
no particle and no edge deeper than the contact tolerance inside another body at any saved
frame (winding numbers against the deformed surfaces: tests/contact_scenes.py)."""
from __future__ import annotations

import numpy as np
import pytest

from contact_scenes import TOLERANCE, deepest_edge_inside, deepest_particle_inside, scene_of
from softbody_app.core import Simulation, build_model

DEFAULT_DT = {"explicit-euler": 1e-3, "midpoint": 1e-3, "rk4": 2e-3, "implicit-euler": 1 / 60}
#: s of simulated time each scene needs for its impact to be over, and the frame interval
DURATION = {"crossing-boxes": 1.5, "edge-on-face": 1.2, "head-on-20": 0.25, "head-on-50": 0.15,
            "plate-20": 0.15, "stack-3": 1.0}
FRAME = 1 / 60


@pytest.mark.parametrize("integrator", sorted(DEFAULT_DT))
@pytest.mark.parametrize("scene", sorted(DURATION))
def test_no_particle_and_no_edge_ends_a_frame_inside_another_body(scene, integrator):
    dt = DEFAULT_DT[integrator]
    model = build_model(scene_of(scene, integrator, dt))
    sim = Simulation(model, integrator, dt)
    every = max(1, int(round(FRAME / dt)))
    worst_particle = worst_edge = 0.0
    for state in sim.steps_in_chunks(int(round(DURATION[scene] / dt)), every):
        assert np.isfinite(state.x).all()
        worst_particle = max(worst_particle, deepest_particle_inside(model, state.x))
        worst_edge = max(worst_edge, deepest_edge_inside(model, state.x))
    assert worst_particle <= TOLERANCE, f"a particle {worst_particle * 1e3:.1f} mm inside"
    assert worst_edge <= TOLERANCE, f"an edge {worst_edge * 1e3:.1f} mm inside"
