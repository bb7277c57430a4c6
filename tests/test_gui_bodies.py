"""The window with several bodies under Xvfb (pytest-qt): the material panel edits the body
picked from its list or clicked in the view, and only that body's springs and masses change."""
import numpy as np
import pytest
from PySide6.QtCore import QPoint, Qt
from PySide6.QtTest import QTest

from softbody_app.core import load_preset
from softbody_app.core.scene import Camera
from softbody_app.render.picking import world_to_display

pytestmark = pytest.mark.gui

SIZE = (800, 600)


def two_small_cubes():
    """The two-cubes preset with 4^3 particles per cube, in the view's own framing."""
    scene = load_preset("two-cubes").with_values({"bodies.0.n": 4, "bodies.1.n": 4})
    return scene.replace(camera=Camera())


@pytest.fixture
def make_window(qtbot):
    from softbody_app.gui.main_window import MainWindow

    def make(scene, docks=True):
        window = MainWindow(scene)
        qtbot.addWidget(window)
        window.resize(*SIZE)
        window.show()
        qtbot.waitExposed(window)
        if not docks:
            for dock in (window.controls_dock, window.material_dock, window.energy_dock):
                dock.hide()
            qtbot.wait(50)
        window._draw()
        return window

    return make


def body_springs(model, body):
    """Mask of the springs whose ends are in ``body``."""
    return model.body[model.spring_ends[:, 0]] == body


def test_material_panel_edits_only_the_body_chosen_in_its_list(make_window, qtbot):
    window = make_window(two_small_cubes())
    panel = window.material_panel
    assert panel.body.isVisible() and panel.body.count() == 2
    before = window.session.model
    assert np.all(before.spring_stiffness == 2000.0)
    # body 2 of 2 (index 1) from the list, then its K for every spring type
    QTest.keyClick(panel.body, Qt.Key_Down)             # the user picks the next entry
    assert panel.body.currentIndex() == 1 and window.session.selected_body == 1
    window.session.step_frame()
    t = window.session.time
    panel.k_all.setValue(5000.0)
    model = window.session.model
    upper, lower = body_springs(model, 1), body_springs(model, 0)
    assert upper.sum() == lower.sum() > 0
    assert np.all(model.spring_stiffness[upper] == 5000.0)
    assert np.all(model.spring_stiffness[lower] == 2000.0)       # body 1 untouched
    np.testing.assert_array_equal(model.spring_ends, before.spring_ends)
    assert window.session.time == t                               # applied live, state kept
    # ... and the scene says so: saving it keeps body 2's springs, body 1's as they were
    bodies = window.session.scene.bodies
    assert bodies[1].springs.shear.stiffness == 5000.0 and bodies[0].springs.shear.stiffness == 2000.0
    # the panel shows each body's own values as the selection moves
    assert panel.k_all.value() == 5000.0
    window.select_body(0)
    assert panel.k_all.value() == 2000.0 and panel.body.currentIndex() == 0
    # a particle mass for body 1 alone
    panel.mass.setValue(0.5)
    mass = window.session.model.mass
    assert np.all(mass[window.session.model.body == 0] == 0.5)
    assert np.all(mass[window.session.model.body == 1] == 1.0)


def test_clicking_a_body_in_the_view_selects_it_for_the_material_panel(make_window, qtbot):
    window = make_window(two_small_cubes(), docks=False)
    widget = window.plotter.interactor
    session = window.session
    assert session.selected_body == 0
    for body in (1, 0):
        x = session.state.x[session.model.body == body]
        ratio = widget.devicePixelRatioF()
        dx, dy = world_to_display(window.plotter, x.mean(axis=0))
        point = QPoint(int(round(dx / ratio)), int(round(widget.height() - dy / ratio)))
        QTest.mouseClick(widget, Qt.LeftButton, Qt.NoModifier, point)
        qtbot.waitUntil(lambda b=body: session.selected_body == b, timeout=3000)
        assert window.material_panel.body.currentIndex() == body
    # a drag turns the camera and selects nothing
    x = session.state.x[session.model.body == 1]
    dx, dy = world_to_display(window.plotter, x.mean(axis=0))
    start = QPoint(int(round(dx)), int(round(widget.height() - dy)))
    QTest.mousePress(widget, Qt.LeftButton, Qt.NoModifier, start)
    for step in range(1, 6):
        QTest.mouseMove(widget, start + QPoint(12 * step, 0))
    QTest.mouseRelease(widget, Qt.LeftButton, Qt.NoModifier, start + QPoint(60, 0))
    qtbot.wait(50)
    assert session.selected_body == 0


def test_particles_per_edge_refines_only_the_selected_cube(make_window, qtbot):
    window = make_window(two_small_cubes())
    window.select_body(1)
    window.scene_panel.n.setValue(5)
    model = window.session.model
    assert [int((model.body == b).sum()) for b in (0, 1)] == [4 ** 3, 5 ** 3]
    assert window.scene_panel.n.value() == 5
    window.select_body(0)
    assert window.scene_panel.n.value() == 4


def test_a_body_of_material_shows_and_edits_its_material(make_window, qtbot):
    """The jelly ball is given by density, Young's modulus and damping ratio: the panel shows
    those instead of K, D and mass, and a new modulus rebuilds its springs from it (K ~ E,
    D = 2 zeta K / omega with omega ~ sqrt(E / rho): D ~ sqrt(E))."""
    window = make_window(load_preset("jelly-ball").replace(camera=Camera()))
    panel = window.material_panel
    assert not panel.body.isVisible()                      # one body: no list to pick from
    assert panel.youngs_modulus.isVisible() and panel.density.isVisible()
    assert not panel.k_all.isVisible() and not panel.mass.isVisible()
    spec = window.session.scene.bodies[0]
    assert panel.youngs_modulus.value() == pytest.approx(spec.youngs_modulus)
    before = window.session.model
    panel.youngs_modulus.setValue(2 * spec.youngs_modulus)
    after = window.session.model
    assert window.session.scene.bodies[0].youngs_modulus == pytest.approx(2 * spec.youngs_modulus)
    np.testing.assert_allclose(after.spring_stiffness, 2 * before.spring_stiffness, rtol=1e-12)
    np.testing.assert_allclose(after.spring_damping, np.sqrt(2) * before.spring_damping, rtol=1e-12)
    np.testing.assert_array_equal(after.mass, before.mass)
