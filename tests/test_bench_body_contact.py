"""The body-contact bench times the scenes it names: the tested stack-3 and the two-cubes
preset with its cubes 5 mm apart, each against its bottom body alone."""
import numpy as np

from contact_scenes import scene_of
from softbody_app.bench.body_contact import GAP, scenes, stack_scene
from softbody_app.core import build_model


def test_the_bench_stack_is_the_tested_stack_3():
    ours, tested = build_model(stack_scene(3)), build_model(scene_of("stack-3"))
    np.testing.assert_array_equal(ours.rest_positions, tested.rest_positions)
    np.testing.assert_array_equal(ours.mass, tested.mass)
    np.testing.assert_array_equal(ours.spring_stiffness, tested.spring_stiffness)
    assert ours.body_contact == tested.body_contact


def test_two_cubes_start_one_gap_apart_and_alone_is_the_bottom_body():
    scene, alone = scenes()["two-cubes"]
    model = build_model(scene)
    y = model.rest_positions[:, 1]
    lower, upper = y[model.body == 0], y[model.body == 1]
    assert abs((upper.min() - lower.max()) - GAP) < 1e-9
    one = build_model(alone)
    np.testing.assert_array_equal(one.rest_positions, model.rest_positions[model.body == 0])
