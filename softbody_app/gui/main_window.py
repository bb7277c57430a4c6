"""The main window: 3D view in the centre, panels in docks, toolbar, status bar, energy plot.

Widgets bind to a Qt-free ``Session``; drawing goes through ``render.view.SceneView``, the
same code as ``softbody render``.  One frame timer drives stepping and drawing at display
rate; a slower read-out timer refreshes the status bar and the energy plot.
"""
from __future__ import annotations

import time


import numpy as np
from PySide6.QtCore import Qt, QTimer
from PySide6.QtGui import QAction, QActionGroup, QImage, QKeySequence
from PySide6.QtWidgets import (QDockWidget, QFileDialog, QInputDialog, QLabel, QMainWindow,
                               QMessageBox, QProgressBar, QScrollArea, QStyle, QVBoxLayout,
                               QWidget)
from pyvistaqt import QtInteractor

from ..core import SceneError, load_preset, load_scene
from ..render.view import DisplayOptions, SceneView, info_text
from .banner import Banner
from .capture import view_pixels, window_with_view
from .display_panel import DisplayPanel
from .energy_plot import EnergyPlot
from .guard import guarded
from .hand import HandController
from .material_panel import MaterialPanel
from .scene_panel import ScenePanel
from .session import Session
from .solver_panel import SolverPanel

FRAME_MS = 16        # frame timer period: about 60 Hz
READOUT_MS = 250     # status bar: 4 Hz
PLOT_EVERY = 2       # energy plot every 2nd read-out (2 Hz): a redraw costs ~50 ms of CPU

KEYS_HELP = """<table>
<tr><td><b>Space</b></td><td>play / pause</td></tr>
<tr><td><b>S</b> or <b>→</b></td><td>single step (one frame)</td></tr>
<tr><td><b>R</b></td><td>reset to t = 0</td></tr>
<tr><td><b>C</b></td><td>reset camera</td></tr>
<tr><td><b>Ctrl+P</b></td><td>save a screenshot of the view</td></tr>
<tr><td><b>Ctrl+M</b></td><td>record an MP4</td></tr>
<tr><td><b>Ctrl+O / Ctrl+S</b></td><td>load / save scene TOML</td></tr>
<tr><td>mouse</td><td>left drag rotate, right drag or wheel zoom, middle drag pan</td></tr>
<tr><td><b>Ctrl</b>+drag or <b>G</b> (grab tool)</td><td>grab the jelly, pull, release to throw</td></tr>
<tr><td><b>Alt</b>+click or <b>P</b> (pin tool)</td><td>pin / unpin the particle under the cursor</td></tr>
</table>"""
#: weight of the newest frame in the frame-time read-out's running means
FRAME_TIME_WEIGHT = 0.1


class MainWindow(QMainWindow):
    def __init__(self, scene, parent=None):
        super().__init__(parent)
        self.setWindowTitle("softbody — jelly cube")
        self.session = Session(scene, frame_interval=FRAME_MS / 1e3)
        self._closing = False
        self._frames = 0
        self._fps = 0.0
        self._fps_clock = time.perf_counter()
        self._last_steps = 0
        self._readout_count = 0
        self.recorder = None          # the RecordingJob in progress
        self.last_recording_message = ""
        #: ms per frame spent stepping, drawing the 3D view and redrawing the energy plot
        #: (running means; the plot's spread over the frames between its redraws)
        self.frame_times = {"step": 0.0, "render": 0.0, "plot": 0.0}

        # centre: banner over the 3D view
        centre = QWidget()
        column = QVBoxLayout(centre)
        column.setContentsMargins(0, 0, 0, 0)
        column.setSpacing(2)
        self.banner = Banner()
        self.banner.use_suggested.connect(self._use_suggested)
        self.banner.use_implicit.connect(self._use_implicit)
        column.addWidget(self.banner)
        # auto_update off: our frame timer renders; the interactor renders on mouse input
        self.plotter = QtInteractor(centre, auto_update=False)
        # pyvista's key bindings ('q' closes the plotter, 'v', 'b', ...) belong to a standalone
        # viewer; in the app the keys are the window's
        if self.plotter.iren is not None:
            self.plotter.iren.clear_key_event_callbacks()
            self._silence_vtk_keys()
        column.addWidget(self.plotter.interactor, 1)
        self.setCentralWidget(centre)

        self._build_panels(scene)
        self.view = SceneView(self.plotter, self.session.model, self._display_options(),
                              camera=scene.camera, info=info_text(self.session.sim))
        self.view.follow_hand(self.session.sim)
        self.hand = HandController(self)
        self.hand.changed.connect(lambda message: self.statusBar().showMessage(message, 5000))
        self._build_actions()
        self._build_status_bar()
        self._build_energy_dock()
        self._sync_widgets()

        self.frame_timer = QTimer(self)
        self.frame_timer.timeout.connect(self._frame)
        self.frame_timer.start(FRAME_MS)
        self.readout_timer = QTimer(self)
        self.readout_timer.timeout.connect(self._readouts)
        self.readout_timer.start(READOUT_MS)
        self._readouts()

    # --- construction -------------------------------------------------------------------
    def _build_panels(self, scene):
        self.scene_panel = ScenePanel(scene)
        self.solver_panel = SolverPanel(scene)
        self.material_panel = MaterialPanel(scene)
        self.display_panel = DisplayPanel()
        self.scene_panel.edited.connect(self.apply_values)
        self.scene_panel.body_edited.connect(self.apply_body_values)
        self.scene_panel.refine_requested.connect(self.refine_body)
        self.scene_panel.preset_chosen.connect(self.load_preset)
        self.scene_panel.load_requested.connect(self._load_dialog)
        self.scene_panel.save_requested.connect(self._save_dialog)
        self.solver_panel.edited.connect(self.apply_values)
        self.solver_panel.realtime_changed.connect(self._set_realtime)
        self.solver_panel.steps_changed.connect(self._set_steps_per_frame)
        self.solver_panel.use_suggested.connect(self._use_suggested)
        self.solver_panel.use_display_step.connect(self._use_display_step)
        self.material_panel.edited.connect(self.apply_values)
        self.material_panel.body_edited.connect(self.apply_body_values)
        self.material_panel.body_chosen.connect(self.select_body)
        self.display_panel.changed.connect(self._display_changed)
        self.display_panel.reset_camera.connect(self._reset_camera)

        # scene and solver on the left, material and display on the right: every control is
        # visible at once on a 900-pixel-high screen, with the energy plot under the view
        self.controls_dock = self._panel_dock("Scene && solver", "controls",
                                              (self.scene_panel, self.solver_panel),
                                              Qt.LeftDockWidgetArea)
        self.material_dock = self._panel_dock("Material && display", "material",
                                              (self.material_panel, self.display_panel),
                                              Qt.RightDockWidgetArea)

    def _panel_dock(self, title, name, panels, area):
        holder = QWidget()
        column = QVBoxLayout(holder)
        column.setContentsMargins(4, 4, 4, 4)
        for panel in panels:
            column.addWidget(panel)
        column.addStretch(1)
        scroll = QScrollArea()
        scroll.setWidget(holder)
        scroll.setWidgetResizable(True)
        scroll.setFrameShape(QScrollArea.NoFrame)
        scroll.setHorizontalScrollBarPolicy(Qt.ScrollBarAlwaysOff)
        scroll.setMinimumWidth(holder.sizeHint().width() + 16)
        dock = QDockWidget(title, self)
        dock.setObjectName(name)
        dock.setWidget(scroll)
        dock.setFeatures(QDockWidget.DockWidgetMovable | QDockWidget.DockWidgetFloatable
                         | QDockWidget.DockWidgetClosable)
        self.addDockWidget(area, dock)
        return dock

    def _build_energy_dock(self):
        self.energy_plot = EnergyPlot()
        self.energy_dock = QDockWidget("Energy", self)
        self.energy_dock.setObjectName("energy")
        self.energy_dock.setWidget(self.energy_plot)
        # the plot spans the window's width under the view and both side docks: time reads
        # best wide, and the panels fit above it on a 900-pixel-high screen
        self.addDockWidget(Qt.BottomDockWidgetArea, self.energy_dock)
        self.view_menu.addAction(self.controls_dock.toggleViewAction())
        self.view_menu.addAction(self.material_dock.toggleViewAction())
        self.view_menu.addAction(self.energy_dock.toggleViewAction())

    def _action(self, text, slot, keys=(), icon=None, tip=""):
        action = QAction(text, self)
        if icon is not None:
            action.setIcon(self.style().standardIcon(icon))
        if keys:
            action.setShortcuts([QKeySequence(k) for k in keys])
        action.setToolTip(f"{tip or text} ({', '.join(keys)})" if keys else (tip or text))
        action.triggered.connect(lambda _checked=False: slot())
        self.addAction(action)  # shortcuts work wherever the focus is in the window
        return action

    def _build_actions(self):
        sp = QStyle.StandardPixmap
        self.play_action = self._action("Play", self.toggle_play, ["Space"], sp.SP_MediaPlay,
                                        "Play / pause")
        self.step_action = self._action("Step", self.step, ["S", "Right"], sp.SP_MediaSkipForward,
                                        "Advance one frame")
        self.reset_action = self._action("Reset", self.reset, ["R"], sp.SP_BrowserReload,
                                         "Back to t = 0")
        self.camera_action = self._action("Camera", self._reset_camera, ["C"], sp.SP_ArrowUp,
                                          "Reset camera")
        self.screenshot_action = self._action("Screenshot", self._screenshot_dialog, ["Ctrl+P"],
                                              sp.SP_DesktopIcon, "Save the 3D view as PNG")
        self.record_action = self._action("Record MP4", self._record_dialog, ["Ctrl+M"],
                                          sp.SP_DialogSaveButton, "Record an MP4 of the run")
        self.load_action = self._action("Load scene…", self._load_dialog, ["Ctrl+O"],
                                        sp.SP_DialogOpenButton)
        self.save_action = self._action("Save scene…", self._save_dialog, ["Ctrl+S"])
        self.window_image_action = self._action("Save window image…", self._window_image_dialog)
        self.save_interaction_action = self._action(
            "Save interaction…", self._save_interaction_dialog,
            tip="Save what the hand did since t = 0 (grabs, drags, releases, pins) as a script "
                "for softbody render --script")
        quit_action = self._action("Quit", self.close, ["Ctrl+Q"])
        # the hand's tools: with neither, left drag turns the camera (Ctrl+drag still grabs,
        # Alt+click still pins)
        self.grab_action = self._action("Grab", lambda: self._set_tool("grab"), ["G"],
                                        tip="Grab tool: left drag pulls the jelly, release throws")
        self.pin_action = self._action("Pin", lambda: self._set_tool("pin"), ["P"],
                                       tip="Pin tool: click pins or unpins a particle")
        tools = QActionGroup(self)
        tools.setExclusionPolicy(QActionGroup.ExclusionPolicy.ExclusiveOptional)
        for action in (self.grab_action, self.pin_action):
            action.setCheckable(True)
            tools.addAction(action)

        toolbar = self.addToolBar("Run")
        toolbar.setObjectName("run")
        toolbar.setToolButtonStyle(Qt.ToolButtonTextBesideIcon)
        for action in (self.play_action, self.step_action, self.reset_action, None,
                       self.grab_action, self.pin_action, None,
                       self.camera_action, self.screenshot_action, self.record_action):
            toolbar.addSeparator() if action is None else toolbar.addAction(action)

        menu = self.menuBar()
        file_menu = menu.addMenu("&File")
        for action in (self.load_action, self.save_action, self.save_interaction_action, None,
                       self.screenshot_action, self.window_image_action, self.record_action, None,
                       quit_action):
            file_menu.addSeparator() if action is None else file_menu.addAction(action)
        run_menu = menu.addMenu("&Simulation")
        for action in (self.play_action, self.step_action, self.reset_action):
            run_menu.addAction(action)
        self.view_menu = menu.addMenu("&View")
        self.view_menu.addAction(self.camera_action)
        self.frame_times_action = QAction("Frame times", self)
        self.frame_times_action.setCheckable(True)
        self.frame_times_action.setToolTip("Show the ms per frame spent stepping, drawing and plotting")
        self.frame_times_action.toggled.connect(lambda on: self.status_labels["frame"].setVisible(on))
        self.view_menu.addAction(self.frame_times_action)
        help_menu = menu.addMenu("&Help")
        help_menu.addAction(self._action("Keyboard shortcuts", self._show_keys, ["F1"]))

    def _build_status_bar(self):
        bar = self.statusBar()
        self.status_labels = {}
        for key, tip in (("time", "simulated time"), ("rate", "simulated seconds per wall second"),
                         ("step", "wall time per step and steps per frame"),
                         ("fps", "frames drawn per second"), ("energy", "total energy"),
                         ("threads", "threads a step uses (--threads, solver.threads; one for a "
                                     "small model, where threads do not pay)"),
                         ("frame", "ms per frame spent stepping the simulation, drawing the 3D view "
                                   "and redrawing the energy plot (running means): what makes a "
                                   "slow frame slow")):
            label = QLabel("")
            label.setToolTip(tip)
            label.setMinimumWidth(90)
            bar.addPermanentWidget(label)
            self.status_labels[key] = label
        self.status_labels["frame"].hide()  # View > Frame times
        self.record_progress = QProgressBar()
        self.record_progress.setMaximumWidth(260)
        self.record_progress.setTextVisible(True)
        self.record_progress.hide()
        bar.addWidget(self.record_progress)

    def _silence_vtk_keys(self):
        """Stop VTK's built-in character keys (w wireframe, 3 stereo, e/q exit, ...).

        A vtkInteractorStyle skips its own OnChar when an observer handles CharEvent.
        """
        style = self.plotter.iren.interactor.GetInteractorStyle()
        if style is not None:
            style.AddObserver("CharEvent", lambda _obj, _event: None)

    # --- helpers ------------------------------------------------------------------------
    def _display_options(self) -> DisplayOptions:
        return DisplayOptions(**self.display_panel.values())

    def _rebuild_view(self, keep_camera: bool) -> None:
        camera = self.plotter.camera_position if keep_camera else None
        self.view.remove()
        self.view = SceneView(self.plotter, self.session.model, self._display_options(),
                              camera=self.session.scene.camera, info=info_text(self.session.sim))
        self.view.follow_hand(self.session.sim)
        if camera is not None:
            self.plotter.camera_position = camera
        self._draw()

    def _sync_widgets(self) -> None:
        scene = self.session.scene
        selected = self.session.selected_body
        self.scene_panel.refresh(scene, selected, self.session.body_info)
        self.solver_panel.refresh(scene)
        self.material_panel.refresh(scene, selected)
        sim = self.session.sim
        self.solver_panel.show_limits(sim.stable_dt_limit(), sim.suggested_dt(), sim.dt,
                                      implicit=sim.integrator_name == "implicit-euler")
        self._sync_play()
        if self.session.divergence is None and self.banner.kind == "divergence":
            self.banner.clear()

    def _sync_play(self) -> None:
        running = self.session.running
        self.play_action.setText("Pause" if running else "Play")
        self.play_action.setIcon(self.style().standardIcon(
            QStyle.StandardPixmap.SP_MediaPause if running else QStyle.StandardPixmap.SP_MediaPlay))

    def _draw(self) -> None:
        start = time.perf_counter()
        self.view.update(self.session.state, info_text(self.session.sim))
        self.plotter.render()
        self._frames += 1
        self._frame_time("render", time.perf_counter() - start)

    def _frame_time(self, part: str, seconds: float) -> None:
        ms = seconds * 1e3
        old = self.frame_times[part]
        self.frame_times[part] = ms if old == 0.0 else old + FRAME_TIME_WEIGHT * (ms - old)

    def frame_times_text(self) -> str:
        t = self.frame_times
        return (f"frame: step {t['step']:.1f} + draw {t['render']:.1f} + plot {t['plot']:.1f} ms")

    # --- the hand ---------------------------------------------------------------------------
    def _set_tool(self, mode: str) -> None:
        action = self.grab_action if mode == "grab" else self.pin_action
        self.hand.mode = mode if action.isChecked() else "camera"

    def set_tool(self, mode: str) -> None:
        """Choose the mouse's tool: "camera", "grab" or "pin" (the toolbar's buttons)."""
        self.grab_action.setChecked(mode == "grab")
        self.pin_action.setChecked(mode == "pin")
        self.hand.mode = mode

    def hand_moved(self) -> None:
        """The hand changed the grab or the pins: show it now if the run is paused."""
        self.view.follow_hand(self.session.sim)
        if not self.session.running:
            self._draw()

    def show_error(self, title: str, message: str) -> None:
        self.banner.show_error(title, message)
        self.statusBar().showMessage(f"{title}: {message}", 10000)

    # --- run control (slots) --------------------------------------------------------------
    @guarded
    def toggle_play(self):
        if self.session.divergence is not None:
            self.statusBar().showMessage("diverged: change dt or the integrator, or reset (R)", 6000)
        self.session.toggle()
        self._sync_play()

    @guarded
    def step(self):
        self._last_steps = self.session.step_frame()
        self._after_stepping()
        self._draw()
        self._sync_play()

    @guarded
    def reset(self):
        self.session.reset()
        self.banner.clear()
        self._draw()
        self._readouts()
        self.statusBar().showMessage("reset to t = 0", 4000)

    @guarded
    def _frame(self):
        if not self.session.running:
            return
        try:
            self.hand.tick()
            start = time.perf_counter()
            self._last_steps = self.session.advance_frame()
            self._frame_time("step", time.perf_counter() - start)
            self._after_stepping()
            self._draw()
        except Exception:
            self.session.pause()  # report once, not sixty times a second
            self._sync_play()
            raise

    def _after_stepping(self):
        exc = self.session.divergence
        if exc is not None and self.banner.kind != "divergence":
            self.banner.show_divergence(exc, self.session.stable_dt_limit())
            self.statusBar().showMessage(str(exc), 15000)
            self._sync_play()

    @guarded
    def _readouts(self):
        now = time.perf_counter()
        if now - self._fps_clock >= 0.2:  # an extra read-out right after one keeps the last rate
            self._fps = self._frames / (now - self._fps_clock)
            self._frames, self._fps_clock = 0, now
        s = self.session
        labels = self.status_labels
        labels["time"].setText(f"t = {s.time:.3f} s")
        rate = s.realtime_factor()
        labels["rate"].setText(f"{rate:.2f}× real time" if rate is not None else "paused")
        per_step = s.seconds_per_step
        labels["step"].setText(f"{per_step * 1e3:.3f} ms/step, {self._last_steps} steps/frame"
                               if per_step is not None else "— ms/step")
        labels["fps"].setText(f"{self._fps:.0f} FPS")
        latest = s.history.latest()
        labels["energy"].setText(f"E = {latest['total'] / 1e3:.3f} kJ" if latest else "")
        threads = s.threads
        labels["threads"].setText(f"{threads} thread{'s' if threads != 1 else ''}")
        self._readout_count += 1
        if self.energy_dock.isVisible() and (self._readout_count % PLOT_EVERY == 1 or not s.running):
            start = time.perf_counter()
            self.energy_plot.refresh(s.history, s.material_changes)
            # the plot's cost per displayed frame: one redraw per PLOT_EVERY read-outs
            frames = PLOT_EVERY * READOUT_MS / FRAME_MS if s.running else 1.0
            self._frame_time("plot", (time.perf_counter() - start) / frames)
        labels["frame"].setText(self.frame_times_text())

    # --- changes from the panels -----------------------------------------------------------
    @guarded
    def apply_values(self, values: dict):
        self._apply(self.session.change, values)

    @guarded
    def apply_body_values(self, values: dict):
        """Values relative to the selected body (``mass``, ``springs.shear.stiffness``, ...)."""
        self._apply(self.session.change_body, values)

    @guarded
    def refine_body(self, n: int):
        """The particles-per-edge box: a finer or coarser lattice of the selected body."""
        self._apply(lambda _values: self.session.refine_body(n), {})

    @guarded
    def select_body(self, index: int):
        """Edit body ``index`` in the material and scene panels (the body list, a click)."""
        message = self.session.select_body(int(index))
        self._sync_widgets()
        self.statusBar().showMessage(message, 4000)

    def _apply(self, change, values: dict):
        old_sim = self.session.sim
        try:
            message = change(values)
        except SceneError as exc:
            self._sync_widgets()  # the panel shows the value still in force
            self.show_error("invalid value", str(exc))
            return
        if self.session.sim is not old_sim:  # a new model, not a live material change
            self._rebuild_view(keep_camera="colliders" not in values)
        self._sync_widgets()
        self._draw()
        self.statusBar().showMessage(message, 6000)

    @guarded
    def load_preset(self, name: str):
        self.load_scene_object(load_preset(name))

    def load_scene_object(self, scene):
        message = self.session.load(scene)
        self._rebuild_view(keep_camera=False)
        self.banner.clear()
        self._sync_widgets()
        self.statusBar().showMessage(message, 6000)

    @guarded
    def _set_realtime(self, on: bool):
        self.session.realtime = bool(on)

    @guarded
    def _set_steps_per_frame(self, steps: int):
        self.session.steps_per_frame = int(steps)

    @guarded
    def _use_suggested(self):
        message = self.session.apply_suggested_dt()
        self.banner.clear()
        self._sync_widgets()
        self._draw()
        self.statusBar().showMessage(message, 8000)

    @guarded
    def _use_display_step(self):
        message = self.session.apply_display_step()
        self._sync_widgets()
        self.statusBar().showMessage(message, 8000)

    @guarded
    def _use_implicit(self):
        self.session.change({"solver.integrator": "implicit-euler"})
        self.session.reset()
        self.session.play()
        self.banner.clear()
        self._sync_widgets()
        self._draw()
        self.statusBar().showMessage("integrator implicit-euler: run reset to t = 0 and playing", 8000)

    @guarded
    def _display_changed(self):
        self.view.set_options(self._display_options())
        self._draw()

    @guarded
    def _reset_camera(self):
        self.view.reset_camera()
        self._draw()

    # --- files and images --------------------------------------------------------------------
    @guarded
    def _load_dialog(self):
        path, _ = QFileDialog.getOpenFileName(self, "Open scene", "", "Scene TOML (*.toml)")
        if path:
            self.open_scene_file(path)

    @guarded
    def open_scene_file(self, path):
        self.load_scene_object(load_scene(path))

    @guarded
    def _save_dialog(self):
        path, _ = QFileDialog.getSaveFileName(self, "Save scene", "scene.toml", "Scene TOML (*.toml)")
        if path:
            from ..core import scene_to_toml
            from ..fileio import write_text_atomic

            write_text_atomic(path, scene_to_toml(self.session.scene))  # whole or not at all
            self.statusBar().showMessage(f"saved {path}", 6000)

    @guarded
    def _save_interaction_dialog(self):
        path, _ = QFileDialog.getSaveFileName(self, "Save interaction", "interaction.toml",
                                              "Interaction script (*.toml)")
        if path:
            self.save_interaction(path)

    def save_interaction(self, path) -> None:
        """Write what the hand did since t = 0 as a ``render --script`` file."""
        script = self.session.interaction_script()
        script.save(path)
        self.statusBar().showMessage(
            f"saved {len(script.events)} hand events to {path} (replay: softbody render --script "
            f"{path} with this scene)", 8000)

    @guarded
    def _screenshot_dialog(self):
        path, _ = QFileDialog.getSaveFileName(self, "Save view image", "softbody.png", "PNG (*.png)")
        if path:
            self.save_view_image(path)
            self.statusBar().showMessage(f"saved {path}", 6000)

    @guarded
    def _window_image_dialog(self):
        path, _ = QFileDialog.getSaveFileName(self, "Save window image", "softbody-window.png",
                                              "PNG (*.png)")
        if path:
            self.save_window_image(path)
            self.statusBar().showMessage(f"saved {path}", 6000)

    def view_image(self) -> np.ndarray:
        """The 3D view showing the current state: (height, width, 3) uint8."""
        self.view.update(self.session.state, info_text(self.session.sim))
        return view_pixels(self.plotter)

    def save_view_image(self, path) -> None:
        from PIL import Image

        from ..fileio import atomic_path

        with atomic_path(path) as temp:  # the temporary keeps .png, from which PIL takes the format
            Image.fromarray(self.view_image()).save(temp)

    def window_image(self) -> QImage:
        self.view.update(self.session.state, info_text(self.session.sim))
        return window_with_view(self, self.plotter)

    def save_window_image(self, path) -> None:
        from PySide6.QtCore import QBuffer, QByteArray, QIODevice

        from ..fileio import write_bytes_atomic

        # encoded in memory and written by Python: a full disk is then an OSError naming its
        # cause, where QImage.save to a file only returns False (and libpng prints to stderr)
        data = QByteArray()
        buffer = QBuffer(data)
        buffer.open(QIODevice.OpenModeFlag.WriteOnly)
        if not self.window_image().save(buffer, "PNG"):
            raise OSError(f"cannot encode the window image for {path}")
        buffer.close()
        write_bytes_atomic(path, bytes(data))

    @guarded
    def _record_dialog(self):
        if self.recorder is not None:
            self.recorder.cancel()
            return
        path, _ = QFileDialog.getSaveFileName(self, "Record video", "softbody.mp4",
                                              "MP4 video (*.mp4);;GIF animation (*.gif)")
        if not path:
            return
        if not path.lower().endswith((".mp4", ".gif")):
            path += ".mp4"
        duration, ok = QInputDialog.getDouble(
            self, "Record video", "Simulated seconds to record (from t = 0, 30 fps, 1280 × 720):",
            self.session.scene.solver.duration, 0.1, 120.0, 1)
        if ok:
            self.start_recording(path, duration)

    @guarded
    def start_recording(self, path, duration: float, fps: float = 30.0, size=(1280, 720)):
        """Record a fresh run of the current settings to ``path`` without blocking the window."""
        from .recording_job import RecordingJob

        job = RecordingJob(self.session.scene, self._display_options(), self.plotter.camera_position,
                           path, duration, fps, size, parent=self)
        job.progress.connect(self._record_progress)
        job.finished.connect(self._record_finished)
        self.recorder = job
        self.record_progress.setRange(0, job.total)
        self.record_progress.setValue(0)
        self.record_progress.show()
        self.record_action.setText("Stop recording")
        self.statusBar().showMessage(f"recording {job.total} frames to {path}…")
        job.start()
        return job

    def _record_progress(self, done: int, total: int, sim_time: float):
        self.record_progress.setValue(done)
        self.record_progress.setFormat(f"recording %p%  (t = {sim_time:.2f} s)")

    def _record_finished(self, message: str):
        self.recorder = None
        self.record_progress.hide()
        self.record_action.setText("Record MP4")
        self.statusBar().showMessage(message, 15000)
        self.last_recording_message = message

    @guarded
    def _show_keys(self):
        QMessageBox.information(self, "Keyboard shortcuts", KEYS_HELP)

    # --- closing -----------------------------------------------------------------------------
    def closeEvent(self, event):
        if not self._closing:
            self._closing = True
            self.frame_timer.stop()
            self.readout_timer.stop()
            if self.recorder is not None:
                self.recorder.cancel()
            self.session.pause()
            self.plotter.close()
        super().closeEvent(event)
