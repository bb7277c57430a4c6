"""The hand in the window under Xvfb (pytest-qt, real mouse events on the 3D view): a drag
pulls the grabbed particle toward the cursor, letting go throws it, a pin holds under
gravity, a live K change keeps t, and the read-outs show what the simulation runs."""
import time

import numpy as np
import pytest
from PySide6.QtCore import QPoint, Qt
from PySide6.QtTest import QTest

from softbody_app.core import load_preset
from softbody_app.core.scene import Camera
from softbody_app.render.picking import drag_point, world_to_display

pytestmark = pytest.mark.gui

SIZE = (800, 600)


@pytest.fixture
def make_window(qtbot):
    from softbody_app.gui.main_window import MainWindow

    def make(scene):
        window = MainWindow(scene)
        qtbot.addWidget(window)
        window.resize(*SIZE)
        window.show()
        qtbot.waitExposed(window)
        for dock in (window.controls_dock, window.material_dock, window.energy_dock):
            dock.hide()
        qtbot.wait(50)
        window._draw()
        return window

    return make


def resting_scene(**values):
    """A 4^3 cube resting on the plane, in the view's own framing."""
    scene = load_preset("plane").with_values(
        {"body.n": 4, "body.rotation": 0.0, "body.center": [0.0, 1.01, 0.0], **values})
    return scene.replace(camera=Camera())


class WallClockMouse:
    """Left-button mouse events on ``widget`` stamped by the wall clock, as a real mouse's
    are: QTest stamps each event its ``delay`` after the one before, and a busy event loop
    (software OpenGL here takes about 0.1 s a frame) must not make a slow drag look like a
    flick to the hand, which times motion by the stamps."""

    def __init__(self, widget, modifiers=Qt.ControlModifier):
        self.widget, self.modifiers, self.last = widget, modifiers, None

    def _delay(self) -> int:
        now = time.perf_counter()
        ms = 1 if self.last is None else max(1, round((now - self.last) * 1e3))
        self.last = now
        return ms

    def press(self, point):
        QTest.mousePress(self.widget, Qt.LeftButton, self.modifiers, point, self._delay())

    def move(self, point):
        QTest.mouseMove(self.widget, point, self._delay())

    def release(self, point):
        QTest.mouseRelease(self.widget, Qt.LeftButton, self.modifiers, point, self._delay())


def widget_point(window, world) -> QPoint:
    """The widget pixel showing a world point."""
    widget = window.plotter.interactor
    ratio = widget.devicePixelRatioF()
    dx, dy = world_to_display(window.plotter, world)
    return QPoint(int(round(dx / ratio)), int(round(widget.height() - dy / ratio)))


def nearest_top_particle(window):
    """A particle of the top face, the one nearest the camera (surely visible)."""
    x = window.session.state.x
    top = np.flatnonzero(x[:, 1] > x[:, 1].max() - 1e-6)
    camera = np.asarray(window.plotter.camera_position[0])
    return int(top[np.argmin(np.linalg.norm(x[top] - camera, axis=1))])


def face_point(window, particle):
    """A point just inside the top face next to ``particle`` (on the surface, pickable)."""
    x = window.session.state.x
    centre = x.mean(axis=0)
    point = x[particle] + 0.15 * (centre - x[particle])
    point[1] = x[particle, 1]
    return point


def run_for(qtbot, window, seconds):
    window.session.play()
    start = window.session.time
    qtbot.waitUntil(lambda: window.session.time >= start + seconds, timeout=20000)
    window.session.pause()


def test_ctrl_drag_pulls_the_particle_toward_the_cursor_and_release_throws_it(make_window, qtbot):
    window = make_window(resting_scene())
    widget = window.plotter.interactor
    mouse = WallClockMouse(widget)
    particle = nearest_top_particle(window)
    start = window.session.state.x[particle].copy()
    press = widget_point(window, face_point(window, particle))
    mouse.press(press)
    grabbed = window.session.sim.grabbed
    assert grabbed is not None  # picked through VTK: the particle under the cursor
    assert np.linalg.norm(window.session.state.x[grabbed] - start) < 1.0
    x0 = window.session.state.x[grabbed].copy()
    # drag 120 px up; the hand's target is on the camera-facing plane through the particle
    window.session.play()
    for dy in range(10, 130, 10):
        mouse.move(press - QPoint(0, dy))
        qtbot.wait(25)
    qtbot.wait(400)
    spring = window.session.sim.grab_spring
    assert spring is not None and window.view.grab_line.n_points == 2
    target = spring.position
    ratio = widget.devicePixelRatioF()
    cursor = press - QPoint(0, 120)
    expected = drag_point(window.plotter, cursor.x() * ratio, (widget.height() - cursor.y()) * ratio, x0)
    expected += x0 - drag_point(window.plotter, press.x() * ratio, (widget.height() - press.y()) * ratio, x0)
    np.testing.assert_allclose(target, expected, atol=1e-6)
    assert target[1] - x0[1] > 0.5  # the cursor went up the screen: the hand went up
    now = window.session.state.x[grabbed]
    assert np.linalg.norm(now - target) < 0.3 * np.linalg.norm(x0 - target)  # pulled to the cursor
    # a quick flick upward and let go as it moves: the particle leaves with the hand's velocity
    for dy in range(160, 280, 40):
        mouse.move(press - QPoint(0, dy))
        qtbot.wait(15)
    mouse.move(press - QPoint(0, 280))
    hand = window.session.sim.grab_spring.velocity
    assert hand[1] > 0.5  # the mouse's, told to the core
    mouse.release(press - QPoint(0, 280))
    assert window.session.sim.grabbed is not None  # released in motion: it follows through
    # the hand follows through at the mouse's velocity for a few steps, then opens
    qtbot.waitUntil(lambda: window.session.sim.grabbed is None, timeout=5000)
    window.session.pause()
    release = window.session.sim.last_release
    assert release.particle == grabbed
    assert release.velocity[1] > 0.5 * hand[1]  # thrown upward, at about the hand's speed
    assert not window.view._hand_actors[0].GetVisibility()


def test_a_stalled_event_loop_neither_carries_the_hand_past_the_cursor_nor_loses_the_throw(
        make_window, qtbot):
    """The event loop blocks for 0.2 s between the moves of a flick and again after the
    release (a busy machine): the next frame steps up to 0.25 s at once.  The target stays
    within one glide (one mouse interval, 15 ms at the flick's speed) of the cursor, and the
    throw still leaves upward with the hand's velocity."""
    import time
    window = make_window(resting_scene())
    widget = window.plotter.interactor
    particle = nearest_top_particle(window)
    press = widget_point(window, face_point(window, particle))
    QTest.mousePress(widget, Qt.LeftButton, Qt.ControlModifier, press)
    grabbed = window.session.sim.grabbed
    x0 = window.session.state.x[grabbed].copy()
    ratio = widget.devicePixelRatioF()

    def cursor_point(dy):
        at = press - QPoint(0, dy)
        point = drag_point(window.plotter, at.x() * ratio, (widget.height() - at.y()) * ratio, x0)
        return point + x0 - drag_point(window.plotter, press.x() * ratio,
                                       (widget.height() - press.y()) * ratio, x0)

    window.session.play()
    qtbot.wait(100)
    overshoot = 0.0
    for dy in range(40, 280, 40):
        QTest.mouseMove(widget, press - QPoint(0, dy), 15)
        time.sleep(0.2)  # the stall: the next frame catches up on it
        qtbot.wait(20)
        spring = window.session.sim.grab_spring
        overshoot = max(overshoot, float(np.linalg.norm(spring.position - cursor_point(dy))))
    speed = float(np.linalg.norm(window.session.sim.grab_spring.velocity))
    assert speed > 5.0  # 40 px per 15 ms: a flick
    assert overshoot <= 1.01 * speed * 0.015 + 1e-9  # one glide past the cursor, no more
    QTest.mouseMove(widget, press - QPoint(0, 280), 15)
    QTest.mouseRelease(widget, Qt.LeftButton, Qt.ControlModifier, press - QPoint(0, 280))
    assert window.session.sim.grabbed is not None  # released in motion: it follows through
    time.sleep(0.2)
    qtbot.waitUntil(lambda: window.session.sim.grabbed is None, timeout=5000)
    window.session.pause()
    # thrown upward: the core let go after the follow-through, not at the late frame's end
    assert window.session.sim.last_release.velocity[1] > 0.5


def test_a_release_after_the_mouse_rested_opens_the_hand_at_once(make_window, qtbot):
    """Stillness is read from the events' times: a button let go 300 ms after the last move
    throws nothing, however busy the event loop was in between."""
    window = make_window(resting_scene())
    widget = window.plotter.interactor
    particle = nearest_top_particle(window)
    press = widget_point(window, face_point(window, particle))
    mouse = WallClockMouse(widget)
    mouse.press(press)
    assert window.session.sim.grabbed is not None
    window.session.play()
    for dy in range(10, 90, 10):
        mouse.move(press - QPoint(0, dy))
        qtbot.wait(25)
    start, wall = window.session.time, time.perf_counter()
    # rest for 0.3 s of simulated time and for several of the mouse's own intervals
    qtbot.waitUntil(lambda: window.session.time >= start + 0.3 and time.perf_counter() > wall + 0.8,
                    timeout=20000)
    mouse.release(press - QPoint(0, 80))
    assert window.session.sim.grabbed is None  # no follow-through: the hand opened
    window.session.pause()


def test_alt_click_pins_a_particle_that_holds_under_gravity(make_window, qtbot):
    scene = load_preset("plane").with_values({"body.n": 4}).replace(camera=Camera())
    window = make_window(scene)
    widget = window.plotter.interactor
    particle = nearest_top_particle(window)
    QTest.mouseClick(widget, Qt.LeftButton, Qt.AltModifier, widget_point(window, face_point(window, particle)))
    pinned = window.session.sim.pinned
    assert len(pinned) == 1
    p = pinned[0]
    assert window.session.scene.body.pinned == (p,)  # saved with the scene
    held = window.session.state.x[p].copy()
    before = window.session.state.x.copy()
    run_for(qtbot, window, 0.5)
    assert np.array_equal(window.session.state.x[p], held)
    # the rest sags from the pin (it bounces there: how far depends on when the run stops)
    assert np.max(before[:, 1] - window.session.state.x[:, 1]) > 0.3
    assert window.view._hand_actors[2].GetVisibility()  # the pin is drawn
    # the pin tool unpins the same particle
    window.set_tool("pin")
    QTest.mouseClick(widget, Qt.LeftButton, Qt.NoModifier, widget_point(window, window.session.state.x[p]))
    assert window.session.sim.pinned == []


def test_live_k_change_keeps_t_and_is_marked_on_the_energy_plot(make_window, qtbot):
    window = make_window(resting_scene())
    window.energy_dock.show()
    run_for(qtbot, window, 0.1)
    t, x = window.session.time, window.session.state.x.copy()
    window.material_panel.k_all.setValue(5000.0)
    assert window.session.time == t
    assert np.array_equal(window.session.state.x, x)
    assert set(window.session.sim.model.spring_stiffness) == {5000.0}
    assert "applied live" in window.statusBar().currentMessage()
    window._readouts()
    assert window.energy_plot.marks == (t,)
    assert window.material_panel.k_all.value() == 5000.0


def test_the_k_slider_sweeps_k_live(make_window, qtbot):
    window = make_window(resting_scene())
    window.material_dock.show()
    run_for(qtbot, window, 0.05)
    t = window.session.time
    slider = window.material_panel.k_slider
    slider.setValue(slider.maximum())  # 1e5 N/m
    assert window.session.time == t
    assert set(window.session.sim.model.spring_stiffness) == {1e5}
    assert window.material_panel.k_all.value() == 1e5
    slider.setValue(slider.minimum())
    assert set(window.session.sim.model.spring_stiffness) == {10.0}
    assert window.session.material_changes == [t, t]


def test_every_field_shows_the_value_the_simulation_runs(make_window):
    scene = load_preset("plane").with_values({"body.n": 20, "body.mass": 0.0002,
                                             "springs.structural.stiffness": 3e7}).replace(camera=Camera())
    window = make_window(scene)
    assert window.scene_panel.n.value() == 20 and window.scene_panel.n.maximum() >= 2 ** 31 - 1
    assert window.material_panel.mass.value() == pytest.approx(0.0002)
    assert window.material_panel.k["structural"].value() == 3e7


def test_frame_time_read_out_and_saving_the_interaction(make_window, qtbot, tmp_path):
    from softbody_app.core.interaction import load_script

    window = make_window(resting_scene())
    window.frame_times_action.setChecked(True)
    window.energy_dock.show()
    run_for(qtbot, window, 0.2)
    window._readouts()
    label = window.status_labels["frame"]
    assert label.isVisible() and label.text().startswith("frame: step ")
    assert window.frame_times["step"] > 0.0 and window.frame_times["render"] > 0.0
    window.set_tool("grab")
    widget = window.plotter.interactor
    particle = nearest_top_particle(window)
    press = widget_point(window, face_point(window, particle))
    QTest.mousePress(widget, Qt.LeftButton, Qt.NoModifier, press)
    QTest.mouseMove(widget, press - QPoint(0, 30))
    QTest.mouseRelease(widget, Qt.LeftButton, Qt.NoModifier, press - QPoint(0, 30))
    path = tmp_path / "hand.toml"
    window.save_interaction(path)
    actions = [e.action for e in load_script(path).events]
    assert actions[0] == "grab" and actions[-1] == "release" and "drag" in actions
