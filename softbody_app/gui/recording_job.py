"""Record an MP4 (or GIF) from the window without blocking it.

Uses the same encoder as ``softbody render`` (``render.recording.VideoRecorder``: pyvista's
imageio-ffmpeg writer, H.264, even frame sizes) on its own offscreen plotter, so the
video does not depend on the window's size.  VTK must render on the GUI thread, so instead
of a worker thread the job writes frames from a zero-interval ``QTimer`` for at most
``SLICE`` seconds per call: the event loop (live view, buttons, Cancel) runs in between.

The video is a fresh run of the current settings from t = 0, frame i at t = i / fps, seen
from the camera the view has when recording starts.
"""
from __future__ import annotations

import time

from PySide6.QtCore import QObject, QTimer, Signal

from ..core import Simulation, SimulationDiverged
from ..render.recording import VideoRecorder, frame_count, steps_to
from ..render.view import SceneView, info_text, make_plotter

SLICE = 0.03  # s of GUI-thread time per timer call: the window keeps over 20 event-loop turns/s


class RecordingJob(QObject):
    progress = Signal(int, int, float)   # frames written, frames in total, simulated time (s)
    finished = Signal(str)               # a message for the status bar, success or not

    def __init__(self, scene, options, camera_position, path, duration: float, fps: float = 30.0,
                 size=(1280, 720), parent=None):
        super().__init__(parent)
        if not duration > 0:
            raise ValueError(f"duration: must be > 0 s (got {duration})")
        self.path = str(path)
        self.sim = Simulation.from_scene(scene)
        self.plotter = make_plotter(size)
        self.view = SceneView(self.plotter, self.sim.model, options, camera=scene.camera,
                              info=info_text(self.sim))
        if camera_position is not None:
            self.plotter.camera_position = camera_position
        self.recorder = VideoRecorder(self.sim, self.view, self.plotter, self.path, fps)
        self.total = frame_count(duration, fps)
        self.done = False
        self._timer = QTimer(self)
        self._timer.setInterval(0)
        self._timer.timeout.connect(self._write_some)

    @property
    def frames_written(self) -> int:
        return self.recorder.frames_written

    def start(self) -> None:
        self.recorder._open()  # the render engineer's encoder settings (MP4 or GIF by suffix)
        self._timer.start()

    def _write_some(self) -> None:
        deadline = time.perf_counter() + SLICE
        rec, sim = self.recorder, self.sim
        try:
            while rec.frames_written < self.total and time.perf_counter() < deadline:
                # the target step count from the start, as VideoRecorder.record: no drift
                target = steps_to(rec.frames_written / rec.fps, sim.dt)
                if target > sim.steps:
                    sim.step(target - sim.steps)
                self.view.update(sim.state, info_text(sim))
                self.plotter.render()
                self.plotter.write_frame()
                rec.frames_written += 1
            self.progress.emit(rec.frames_written, self.total, sim.time)
            if rec.frames_written >= self.total:
                self._finish(f"recorded {self.total} frames ({sim.time:.2f} s simulated) to {self.path}")
        except SimulationDiverged as exc:
            self._finish(f"recording stopped, {exc}; {rec.frames_written} frames kept in {self.path}")
        except Exception as exc:  # noqa: BLE001 - e.g. disk full: report, never abort the app
            self._finish(f"recording failed after {rec.frames_written} frames: {exc}; "
                         f"{self.path} not written", keep=False)

    def cancel(self) -> None:
        if not self.done:
            self._finish(f"recording cancelled; {self.recorder.frames_written} frames kept in {self.path}")

    def _finish(self, message: str, keep: bool = True) -> None:
        self.done = True
        self._timer.stop()
        try:
            # a closed file is a playable video, whatever stopped us; it was written beside
            # the path and only now replaces any old file of that name (fileio.AtomicFile)
            self.recorder.close(keep)
        except Exception as exc:  # noqa: BLE001 - report, never abort the app
            message = f"recording failed while closing {self.path}: {exc}"
        self.plotter.close()
        self.finished.emit(message)
