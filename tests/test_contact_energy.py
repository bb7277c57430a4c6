"""Impacts on a collider, and the move back onto its surface, never add energy.

A stiff cube dropped flat from 2 m onto the plane: its lowest layer ends the contact step
below the plane and is moved back onto it while the layers above stay where the step left
them, compressing stiff springs.  Without ``projection_work`` that move added energy (RK4 at
2 ms, K = 1e5, e = 1: 6.4 % of the total on the first contact step; docs/contact.md).  With
restitution 1 and the continuous model's only losses being dampers, friction and the slow
end of the restitution law, the total energy (kinetic + spring + gravity) after arrival may
never exceed its value on arrival.
"""
from __future__ import annotations

import numpy as np
import pytest

from softbody_app.core import build_model, load_preset
from softbody_app.core.energy import energies
from softbody_app.core.simulation import Simulation

FLOOR = -1.0  # the plane preset's plane, y = -1 m


def stiff_drop(stiffness, damping, restitution):
    values = {"body.n": 6, "body.rotation": 0.0, "body.center": [0.0, FLOOR + 4.0, 0.0],
              "contact.restitution": restitution}
    for kind in ("structural", "shear", "bending"):
        values[f"springs.{kind}.stiffness"] = stiffness
        values[f"springs.{kind}.damping"] = damping
    return build_model(load_preset("plane").with_values(values))


# each at its default dt; explicit Euler at 1 ms diverges in free flight (before any
# contact) with K = 1e5, so it drops a cube as stiff as it can integrate there
CASES = [("explicit-euler", 1e-3, 4e4, 60.0), ("midpoint", 1e-3, 1e5, 60.0),
         ("rk4", 2e-3, 1e5, 0.0), ("implicit-euler", 1 / 60, 1e5, 0.0)]


@pytest.mark.parametrize("restitution", [1.0, 0.8])
@pytest.mark.parametrize("name, dt, stiffness, damping", CASES)
def test_a_stiff_cube_never_gains_energy_from_its_impact(name, dt, stiffness, damping, restitution):
    model = stiff_drop(stiffness, damping, restitution)
    sim = Simulation(model, name, dt)
    total, lowest, height = [], [], []  # J, m, m
    for _ in range(int(round(1.1 / dt))):
        total.append(energies(model, sim.state)["total"])
        lowest.append(sim.state.x[:, 1].min())
        height.append(sim.state.x[:, 1].mean())
        sim.step(1)
    total, lowest, height = map(np.array, (total, lowest, height))
    first = int(np.argmax(lowest <= FLOOR + 1e-9))
    assert first > 1, "the cube never reached the plane"
    arrival = total[first - 1]
    # explicit Euler gains m g^2 h^2 / 2 a step in free flight by itself (the others nothing):
    # the contact may not add to what the integrator's own flight step gives
    flight = max(0.0, total[first - 1] - total[first - 2])
    allowed = flight * np.arange(len(total) - first + 1)[1:] + 1e-9 * abs(arrival)
    gain = total[first:] - arrival
    assert np.all(gain <= allowed), (first * dt, np.max(gain - allowed))
    if name != "implicit-euler" and restitution == 1.0:
        # and it did bounce: its centre rose again after the impact (implicit Euler's
        # numerical damping at 1/60 s absorbs this bounce)
        bottom = first + int(np.argmin(height[first:]))
        assert height[bottom:].max() - height[bottom] > 0.5
