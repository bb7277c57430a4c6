"""The desktop window under Xvfb (pytest-qt): panels, run control, picture, divergence, closing."""
import numpy as np
import pytest

from softbody_app.core import INTEGRATOR_NAMES, load_preset
from softbody_app.core.scene import Camera

pytestmark = pytest.mark.gui

SIZE = (800, 600)  # fits pytest-xvfb's default 800 x 600 screen


def small_scene(**values):
    """The plane preset with a 4^3 body and the view's own framing (whole cube in view)."""
    scene = load_preset("plane").with_values({"body.n": 4, **values})
    return scene.replace(camera=Camera())


@pytest.fixture
def make_window(qtbot):
    from softbody_app.gui.main_window import MainWindow

    def make(scene):
        window = MainWindow(scene)
        qtbot.addWidget(window)
        window.resize(*SIZE)
        window.show()
        qtbot.waitExposed(window)
        # Xvfb has no window manager to activate windows; shortcuts need an active window
        window.windowHandle().requestActivate()
        qtbot.waitUntil(window.isActiveWindow, timeout=5000)
        return window

    return make


def view_only(window, qtbot):
    """Hide the docks so the 3D view gets the whole small test screen."""
    for dock in (window.controls_dock, window.material_dock, window.energy_dock):
        dock.hide()
    qtbot.wait(30)
    return window.view_image().astype(float)


def jelly_mask(image):
    """Pixels of the cube's red jelly (#e0474c shaded): red well above green and blue."""
    r, g, b = image[..., 0], image[..., 1], image[..., 2]
    return (r > 60) & (r > g + 40) & (r > b + 40)


def test_window_opens_with_the_default_scene_and_every_panel(make_window):
    window = make_window(load_preset("plane"))
    session = window.session
    assert session.model.num_particles == 1000 and session.model.num_springs == 12876
    for panel in (window.scene_panel, window.solver_panel, window.material_panel,
                  window.display_panel, window.energy_plot):
        assert panel.isVisible()
    assert window.scene_panel.terrain.currentData() == "plane"
    assert window.solver_panel.integrator.currentData() == "explicit-euler"
    assert window.solver_panel.dt.value() == pytest.approx(1.0)      # ms
    assert window.solver_panel.dt.suffix() == " ms"
    assert window.material_panel.k_all.value() == 2000.0
    assert window.material_panel.k_all.suffix() == " N/m"
    # the stable limit printed next to dt is the core's (2.05 ms for the reference scene)
    limit_ms = session.sim.stable_dt_limit() * 1e3
    assert 1.9 < limit_ms < 2.2
    assert f"{limit_ms:.3g} ms" in window.solver_panel.limit.text()
    total = session.sim.energies()["total"]
    assert window.status_labels["energy"].text() == f"E = {total / 1e3:.3f} kJ"


def test_each_terrain_builds_a_new_running_model(make_window):
    window = make_window(small_scene())
    combo = window.scene_panel.terrain
    actors_on_plane = len(window.plotter.renderer.actors)
    # the sphere terrain is the sphere preset's: the ball on a floor
    expected = {"plane": ("plane",), "tilted-plane": ("plane",), "sphere": ("sphere", "plane"),
                "bowl": ("bowl",), "none": ()}
    seen = []
    for index in range(combo.count()):
        if combo.itemData(index) == "custom":
            continue
        window.step()
        model = window.session.model
        combo.setCurrentIndex(index)
        combo.activated.emit(index)
        name = combo.itemData(index)
        assert window.session.model is not model
        assert window.view.model is window.session.model
        assert tuple(c.kind for c in window.session.model.colliders) == expected[name]
        assert window.session.time == 0.0 and combo.currentData() == name
        seen.append(name)
    assert sorted(seen) == sorted(expected)
    # back on the plane: the old views' actors were all removed, none leaked
    combo.setCurrentIndex(combo.findData("plane"))
    combo.activated.emit(combo.currentIndex())
    assert len(window.plotter.renderer.actors) == actors_on_plane
    # the tilted plane's normal is (1, 1, 0)/sqrt(2): a different model from the flat plane
    combo.setCurrentIndex(combo.findData("tilted-plane"))
    combo.activated.emit(combo.currentIndex())
    np.testing.assert_allclose(window.session.model.colliders[0].normal, [0.5 ** 0.5, 0.5 ** 0.5, 0])


def test_each_integrator_applies_at_once_and_runs(make_window):
    window = make_window(small_scene())
    combo = window.solver_panel.integrator
    assert [combo.itemData(i) for i in range(combo.count())] == list(INTEGRATOR_NAMES)
    model = window.session.model
    finals = {}
    for index, name in enumerate(INTEGRATOR_NAMES):
        window.reset()
        combo.setCurrentIndex(index)
        combo.activated.emit(index)
        sim = window.session.sim
        assert sim.integrator_name == name and window.session.model is model
        steps = window.session.step_frame()
        window.step()
        assert sim.steps == 2 * steps
        assert window.session.time == pytest.approx(2 * steps * sim.dt, rel=1e-12)
        finals[name] = window.session.state.x.copy()
    # four different update rules give four different states after the same steps
    names = list(finals)
    for i in range(len(names)):
        for j in range(i + 1, len(names)):
            assert not np.array_equal(finals[names[i]], finals[names[j]]), (names[i], names[j])


def test_cg_preconditioner_choice_reaches_the_implicit_solver(make_window):
    """The solver panel's preconditioner box sets solver.coarse_level, and the implicit
    solver then uses the coarse level on a step that needs Newton iterations (a spinning
    cube); it is disabled for the explicit integrators, which solve nothing."""
    window = make_window(small_scene(**{"solver.integrator": "implicit-euler", "solver.dt": 1 / 60,
                                        "body.angular_velocity": [0.0, 2.0, 0.0]}))
    combo = window.solver_panel.coarse_level
    assert combo.isEnabled() and combo.currentData() == "auto"
    combo.setCurrentIndex(combo.findData("on"))
    combo.activated.emit(combo.currentIndex())
    sim = window.session.sim
    assert window.session.scene.solver.coarse_level == "on" and sim.integrator.coarse_level == "on"
    window.step()
    assert sim.integrator.counters["newton_iterations"] > 0
    assert sim.integrator.counters["coarse_level_steps"] == sim.steps
    integrators = window.solver_panel.integrator
    integrators.setCurrentIndex(integrators.findData("rk4"))
    integrators.activated.emit(integrators.currentIndex())
    assert not combo.isEnabled()


def test_adaptive_integrator_and_its_tolerances_from_the_solver_panel(make_window):
    """Choosing dopri5 enables the tolerance fields; a typed rtol reaches the running
    integrator, a bad one is the core's one-line message in the status bar, and each frame
    still lands on its steps of dt."""
    window = make_window(small_scene())
    panel = window.solver_panel
    assert not panel.rtol.isEnabled() and not panel.atol.isEnabled()  # explicit Euler: no tolerance
    combo = panel.integrator
    combo.setCurrentIndex(combo.findData("dopri5"))
    combo.activated.emit(combo.currentIndex())
    assert panel.rtol.isEnabled() and panel.atol.isEnabled() and panel.rtol.text() == "1e-06"
    panel.rtol.setText("1e-4")
    panel.rtol.editingFinished.emit()
    panel.atol.setText("1e-5, 1e-3")
    panel.atol.editingFinished.emit()
    sim = window.session.sim
    assert sim.integrator_name == "dopri5"
    assert (sim.integrator.rtol, sim.integrator.atol_x, sim.integrator.atol_v) == (1e-4, 1e-5, 1e-3)
    panel.rtol.setText("tight")
    panel.rtol.editingFinished.emit()
    assert "solver.rtol" in window.statusBar().currentMessage() and sim.integrator.rtol == 1e-4
    steps = window.session.step_frame()
    assert window.session.time == pytest.approx(steps * sim.dt, rel=1e-12)
    assert sim.stats["steps"] >= 1 and sim.stats["force_evaluations"] >= 6


def test_play_pause_step_and_reset_from_the_keyboard(make_window, qtbot):
    from PySide6.QtCore import Qt

    window = make_window(small_scene())
    session = window.session
    window.solver_panel.realtime.setChecked(False)
    window.solver_panel.steps.setValue(5)
    assert not session.realtime and session.steps_per_frame == 5
    window.plotter.interactor.setFocus()
    qtbot.keyClick(window.plotter.interactor, Qt.Key_Space)
    assert session.running
    qtbot.waitUntil(lambda: session.time > 0.05, timeout=10000)
    qtbot.keyClick(window.plotter.interactor, Qt.Key_Space)
    assert not session.running
    held = session.time
    qtbot.wait(150)  # about nine frame-timer periods
    assert session.time == held
    steps = session.sim.steps
    qtbot.keyClick(window.plotter.interactor, Qt.Key_S)
    assert session.sim.steps == steps + 5
    assert session.time == pytest.approx(held + 5 * session.sim.dt, rel=1e-9)
    qtbot.keyClick(window.plotter.interactor, Qt.Key_Right)
    assert session.sim.steps == steps + 10
    assert not np.array_equal(session.state.x, session.model.rest_positions)
    qtbot.keyClick(window.plotter.interactor, Qt.Key_R)
    assert session.time == 0.0
    np.testing.assert_array_equal(session.state.x, session.model.rest_positions)
    np.testing.assert_array_equal(session.state.v, session.model.initial_velocities)


def test_view_shows_the_cube_where_it_projects(make_window, qtbot):
    window = make_window(small_scene())
    image = view_only(window, qtbot)
    assert image.std() > 10.0  # not a blank (single-colour) frame
    mask = jelly_mask(image)
    assert mask.mean() > 0.01  # the cube covers more than 1 % of the view
    # the cube's centre, projected by the view's camera, lies inside the red blob
    renderer = window.plotter.renderer
    renderer.SetWorldPoint(*window.session.state.x.mean(axis=0), 1.0)
    renderer.WorldToDisplay()
    cx, cy, _ = renderer.GetDisplayPoint()
    height, width = mask.shape
    scale = width / window.plotter.interactor.width()  # display points vs image pixels
    col, row = int(cx * scale), int(height - 1 - cy * scale)
    rows, cols = np.nonzero(mask)
    assert rows.min() <= row <= rows.max() and cols.min() <= col <= cols.max()
    assert mask[row - 3:row + 4, col - 3:col + 4].mean() > 0.5


def test_toggling_springs_changes_the_picture(make_window, qtbot):
    window = make_window(small_scene())
    before = view_only(window, qtbot)
    window.display_panel.surface.setChecked(False)
    window.display_panel.springs["structural"].setChecked(True)
    springs = window.view_image().astype(float)
    changed = (np.abs(springs - before).max(axis=2) > 30).mean()
    assert changed > 0.01  # more than 1 % of the pixels differ
    assert jelly_mask(springs).mean() < 0.2 * jelly_mask(before).mean()  # surface gone
    window.display_panel.springs["structural"].setChecked(False)
    window.display_panel.surface.setChecked(True)
    again = window.view_image().astype(float)
    assert (np.abs(again - before).max(axis=2) > 30).mean() < 0.001  # same picture back


def test_divergence_shows_the_banner_and_the_suggested_dt_runs(make_window, qtbot):
    from PySide6.QtCore import Qt

    window = make_window(small_scene(**{"solver.dt": 0.01}))
    session = window.session
    limit = session.sim.stable_dt_limit()
    assert 0.01 > 2 * limit
    window.solver_panel.realtime.setChecked(False)
    window.solver_panel.steps.setValue(20)
    window.toggle_play()
    qtbot.waitUntil(lambda: window.banner.isVisible(), timeout=10000)
    assert window.banner.kind == "divergence" and not session.running
    assert "explicit-euler" in window.banner.message.text()
    assert "10 ms" in window.banner.message.text()
    assert window.play_action.text() == "Play"
    # the view keeps the last finite state: no NaN reaches the drawing
    assert np.isfinite(session.state.x).all()
    assert np.isfinite(np.asarray(window.view.surface.points)).all()
    suggested = session.divergence.suggested_dt
    assert suggested < limit
    assert f"{suggested * 1e3:.3g} ms" in window.banner.suggest.text()
    qtbot.mouseClick(window.banner.suggest, Qt.LeftButton)
    assert session.sim.dt == suggested and session.running and not window.banner.isVisible()
    assert window.solver_panel.dt.value() == pytest.approx(suggested * 1e3, abs=1e-3)
    qtbot.waitUntil(lambda: session.time > 1.0, timeout=20000)
    assert session.divergence is None and np.isfinite(session.state.x).all()


def test_errors_are_shown_in_the_banner_not_raised(make_window, tmp_path):
    window = make_window(small_scene())
    model = window.session.model
    window.apply_values({"body.n": 1})  # the core rejects n < 2
    assert window.banner.kind == "error" and "body.n" in window.banner.message.text()
    assert window.session.model is model and window.scene_panel.n.value() == 4
    bad = tmp_path / "bad.toml"
    bad.write_text("[body]\nn = 'ten'\n")
    window.open_scene_file(str(bad))
    assert window.banner.kind == "error" and "body.n" in window.banner.message.text()
    assert window.session.model is model


def test_window_closes_cleanly(make_window, qtbot):
    from PySide6.QtCore import QTimer

    window = make_window(small_scene())
    window.toggle_play()
    qtbot.waitUntil(lambda: window.session.time > 0.01, timeout=10000)
    plotter = window.plotter
    window.close()
    assert not window.session.running
    assert [t for t in window.findChildren(QTimer) if t.isActive()] == []
    assert plotter._closed
    assert not plotter.render_timer.isActive()


def test_recording_writes_the_video_while_the_window_keeps_running(make_window, qtbot, tmp_path):
    import imageio.v2 as imageio

    window = make_window(small_scene())
    window.solver_panel.realtime.setChecked(False)
    window.toggle_play()  # the live run goes on while recording
    path = tmp_path / "run.mp4"
    job = window.start_recording(str(path), duration=1.0, fps=12, size=(320, 240))
    assert job is not None and job.total == 12
    live_start = window.session.time
    qtbot.waitUntil(lambda: window.recorder is None, timeout=60000)
    assert job.frames_written == 12 and "recorded 12 frames" in window.last_recording_message
    # the event loop kept turning: the live simulation advanced during the recording
    assert window.session.time > live_start
    # the recorded run is a fresh one from t = 0: frame 11 at t = 11/12 s
    assert job.sim.time == pytest.approx(11 / 12, abs=job.sim.dt)
    reader = imageio.get_reader(str(path))
    frames = [frame for frame in reader]
    reader.close()
    assert len(frames) == 12 and frames[0].shape == (240, 320, 3)
    assert jelly_mask(frames[0].astype(float)).mean() > 0.005  # the cube is in the video
    assert job.plotter._closed  # the offscreen plotter is released


def test_vtk_character_keys_do_not_change_the_view(make_window, qtbot):
    from PySide6.QtCore import Qt

    window = make_window(small_scene())
    before = view_only(window, qtbot)
    window.plotter.interactor.setFocus()
    for key in (Qt.Key_W, Qt.Key_3, Qt.Key_Q, Qt.Key_E, Qt.Key_F, Qt.Key_P):  # VTK's defaults
        qtbot.keyClick(window.plotter.interactor, key)
    after = window.view_image().astype(float)
    assert not window.plotter._closed
    assert (np.abs(after - before).max(axis=2) > 30).mean() < 0.001


def test_a_scene_file_loads_into_every_panel(make_window, tmp_path):
    from softbody_app.core import save_scene

    window = make_window(small_scene())
    scene = small_scene(**{"body.n": 5, "solver.dt": 0.0005, "body.mass": 0.25,
                           "colliders": [{"type": "bowl"}, {"type": "sphere"}]})
    path = tmp_path / "two.toml"
    save_scene(scene, path)
    window.open_scene_file(str(path))
    assert window.banner.kind is None
    assert window.session.model.num_particles == 125
    assert tuple(c.kind for c in window.session.model.colliders) == ("bowl", "sphere")
    assert window.scene_panel.n.value() == 5
    assert window.scene_panel.terrain.currentData() == "custom"
    assert window.solver_panel.dt.value() == pytest.approx(0.5)  # ms
    assert window.material_panel.mass.value() == pytest.approx(0.25)
    np.testing.assert_allclose(window.session.model.mass, 0.25)


def test_model_changes_restart_and_say_so_solver_changes_apply_live(make_window):
    window = make_window(small_scene())
    window.step()
    model, t = window.session.model, window.session.time
    window.solver_panel.dt.setValue(0.5)  # ms
    assert window.session.sim.dt == pytest.approx(5e-4) and window.session.model is model
    assert window.session.time == t and "applied" in window.statusBar().currentMessage()
    # a material constant applies live too (issue 23): same run, same t
    window.material_panel.k_all.setValue(750.0)
    assert window.session.time == t and "applied live" in window.statusBar().currentMessage()
    np.testing.assert_array_equal(window.session.model.spring_stiffness, 750.0)
    assert [window.material_panel.k[kind].value() for kind in window.material_panel.k] == [750.0] * 3
    # the particles themselves (n) need a new model and restart
    window.scene_panel.n.setValue(3)
    assert window.session.model is not model and window.session.time == 0.0
    assert "new model, run reset" in window.statusBar().currentMessage()
    np.testing.assert_array_equal(window.session.model.spring_stiffness, 750.0)


def test_divergence_banner_offers_implicit_euler_which_runs_at_the_same_dt(make_window, qtbot):
    from PySide6.QtCore import Qt

    window = make_window(small_scene(**{"solver.dt": 0.01}))
    session = window.session
    window.solver_panel.realtime.setChecked(False)
    window.solver_panel.steps.setValue(20)
    window.toggle_play()
    qtbot.waitUntil(lambda: window.banner.kind == "divergence", timeout=10000)
    qtbot.mouseClick(window.banner.implicit, Qt.LeftButton)
    assert session.sim.integrator_name == "implicit-euler" and session.sim.dt == 0.01
    assert window.solver_panel.integrator.currentData() == "implicit-euler"
    qtbot.waitUntil(lambda: session.time > 1.5, timeout=30000)  # through the landing
    assert session.divergence is None
    # resting on the plane at y = -1: no particle more than the contact tolerance below it
    assert session.state.x[:, 1].min() > -1.0 - 0.02


def test_implicit_euler_offers_one_step_per_displayed_frame(make_window):
    """Implicit Euler has no stability limit to suggest; the solver panel's button offers the
    step it is for instead, one per displayed frame (1/60 s), applied live: the run goes on
    from its state, and a frame then takes a single step."""
    window = make_window(small_scene())
    panel = window.solver_panel
    assert panel.use.text() == "Use"               # explicit Euler: its suggested stable dt
    combo = panel.integrator
    combo.setCurrentIndex(combo.findData("implicit-euler"))
    combo.activated.emit(combo.currentIndex())
    assert panel.use.isEnabled() and panel.use.text() == "Use 16.7 ms"
    window.step()
    time, x = window.session.time, window.session.state.x.copy()
    panel.use.click()
    sim = window.session.sim
    assert sim.dt == pytest.approx(1 / 60, rel=1e-12) and panel.dt.value() == pytest.approx(1e3 / 60, abs=1e-3)
    assert window.session.time == time and np.array_equal(window.session.state.x, x)
    assert not panel.use.isEnabled()              # already one step per frame
    assert window.session.step_frame() == 1
    assert window.session.time == pytest.approx(time + 1 / 60, rel=1e-12)
    combo.setCurrentIndex(combo.findData("rk4"))
    combo.activated.emit(combo.currentIndex())
    assert panel.use.text() == "Use"               # back to the explicit suggestion
