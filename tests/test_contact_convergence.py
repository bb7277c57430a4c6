"""With contact, every integrator converges to one solution of the contact model (issue 20).

The tilted drop (``bench.contact_precision.drop_scene``, n = 6, 1 s): a tilted cube thrown
sideways lands on a corner at 4.1 m/s, bounces, rocks onto its face and slides under friction.
Before contact was part of every explicit stage, with a 1 cm contact band, the errors of
explicit Euler, midpoint and RK4 stayed near 0.5 % of the edge whatever the dt (observed orders
0.53, 0.40, 0.02).  Here each explicit method is measured against a converged reference (RK4 at
1/32 ms, checked by midpoint at 1/16 ms), in the dt range where its error is first order (the
coarse end is irregular: an impact or a stick-slip change that lands one step earlier or later;
explicit Euler's own error is 20x midpoint's, so its range is 8x finer); implicit Euler against
itself at dt / 8 and against the same reference (until its rebounds carried Coulomb friction
its converged solution sat about 0.15 % of the edge from the explicit methods': see
docs/implicit-contact.md, section 7).

The issue's own protocol (each method against itself at dt / 8) is asserted too, for explicit
Euler, midpoint and RK4 from 1 ms down, with the restitution continuous in the approach speed
(``contact_law``; the old step at the threshold held explicit Euler at 0.61 and midpoint at
0.84); at 2-0.5 ms midpoint and RK4 read lower, from the 2 ms runs, whose error belongs to the
landing's slow bounces (docs/contact.md, "The issue's protocol at 2 ms").
"""
from __future__ import annotations

import numpy as np
import pytest

from softbody_app.bench.contact_precision import drop_scene, reference
from softbody_app.bench.reference import position_error
from softbody_app.bench.timing import run_steps
from softbody_app.core import build_model

DURATION = 1.0
AGREEMENT = 2e-3   # 0.2 % of the edge: the finest runs of all four integrators agree this well


def order(dts, errors) -> float:
    return float(np.polyfit(np.log(dts), np.log(errors), 1)[0])


REFERENCE_DT = 1 / 32000


@pytest.fixture(scope="module")
def drop():
    model = build_model(drop_scene(6))
    return model, reference(model, DURATION, REFERENCE_DT, {})


@pytest.fixture(scope="module")
def final_positions(drop):
    """Final positions of the drop by (integrator, dt), each run once for the whole module."""
    model, ref = drop
    cache = {(ref["method"], REFERENCE_DT): ref["x"]}

    def run(name, dt):
        steps = int(round(DURATION / dt))
        key = (name, DURATION / steps)
        if key not in cache:
            cache[key] = run_steps(model, name, DURATION / steps, steps, {})["x"]
        return cache[key]
    return run


def test_the_reference_is_converged(drop):
    model, ref = drop
    # midpoint at twice the reference dt lands 2.6e-5 of the edge (0.1 mm) from RK4: at first order
    # the reference's own error is about half that, a quarter of the smallest error measured below
    assert ref["check_error"] < 5e-5
    # and the drop really is a contact scene: the cube ends on the plane, after a bounce
    assert ref["x"][:, 1].min() == pytest.approx(-1.0, abs=1e-9)


@pytest.mark.parametrize("name, dts", [
    ("explicit-euler", (1.25e-4, 6.25e-5, 3.125e-5)),
    ("midpoint", (1e-3, 5e-4, 2.5e-4)),
    ("rk4", (1e-3, 5e-4, 2.5e-4)),
])
def test_explicit_methods_converge_to_the_reference_at_first_order(drop, final_positions, name, dts):
    model, ref = drop
    errors = [position_error(final_positions(name, dt), ref["x"], model.size) for dt in dts]
    assert min(errors) > 1e-6, errors            # contact error, not round-off: these runs hit the plane
    assert order(dts, errors) >= 0.8, errors     # measured 1.11, 0.94, 1.03
    assert errors[-1] < AGREEMENT / 4, errors    # measured 5.5e-5, 1.4e-4, 1.4e-4


PROTOCOL_DTS = (1e-3, 5e-4, 2.5e-4)


@pytest.mark.parametrize("name", ["explicit-euler", "midpoint", "rk4"])
def test_the_issues_protocol_each_method_against_itself_at_dt_over_8(drop, final_positions, name):
    model, _ = drop
    errors = [position_error(final_positions(name, dt), final_positions(name, dt / 8), model.size)
              for dt in PROTOCOL_DTS]
    assert min(errors) > 1e-6, errors
    # measured 2.47 (explicit Euler: 1.47e-2, 6.15e-3, 4.8e-4), 0.93 (midpoint: 4.49e-4, 2.35e-4,
    # 1.25e-4), 0.97 (RK4: 4.69e-4, 2.28e-4, 1.22e-4); with the restitution's step at the
    # threshold 0.61 and 0.84 for the first two, and with the 1 cm contact band 0.40 and 0.02
    assert order(PROTOCOL_DTS, errors) >= 0.8, errors


def test_the_protocols_finest_runs_agree(drop, final_positions):
    """The explicit methods' finest runs of the protocol (dt = 1/32 ms) lie within 0.2 % of the
    edge of each other: they converge to one solution (measured 5.2e-5 at most)."""
    model, _ = drop
    finest = {name: final_positions(name, PROTOCOL_DTS[-1] / 8) for name in ("explicit-euler", "midpoint", "rk4")}
    names = list(finest)
    for i, first in enumerate(names):
        for second in names[i + 1:]:
            assert position_error(finest[first], finest[second], model.size) < AGREEMENT, (first, second)


def test_implicit_euler_converges_and_agrees_with_the_explicit_methods(drop, final_positions):
    model, ref = drop
    dts = (8e-3, 4e-3, 2e-3)
    name = "implicit-euler"
    errors = [position_error(final_positions(name, dt), final_positions(name, dt / 8), model.size)
              for dt in dts]
    assert order(dts, errors) >= 0.8, errors     # measured 1.03 (errors 1.16e-2, 5.75e-3, 2.80e-3)
    # and to the explicit methods' solution, at first order: without Coulomb friction on the
    # rebound's impulse it stalled at 1.3-1.7e-3 from 2 ms down (0.59 over 2-0.5 ms)
    fine = (2e-3, 1e-3, 5e-4, 2.5e-4)
    against = [position_error(final_positions(name, dt), ref["x"], model.size) for dt in fine]
    assert order(fine[1:], against[1:]) >= 0.8, against   # measured 0.97 (1.54e-3, 7.68e-4, 3.96e-4)
    assert against[-1] < AGREEMENT / 4, against           # measured 4.0e-4 (was 1.7e-3)
