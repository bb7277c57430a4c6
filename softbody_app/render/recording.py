"""Offscreen videos and stills of a running simulation.

Simulated time and frame time are decoupled: frame ``i`` shows the state at t = i / fps (s),
reached with as many integrator steps of ``dt`` as that needs.  The step target is tracked
from the start (round(t_i / dt) steps in total), so no drift accumulates when 1/fps is not a
multiple of dt.
"""
from __future__ import annotations

from pathlib import Path

from .view import info_text

#: H.264 (yuv420p) needs even frame sizes; imageio-ffmpeg would otherwise resize silently
MACRO_BLOCK = 2
VIDEO_SUFFIXES = (".mp4", ".gif")


def frame_count(duration: float, fps: float) -> int:
    """Frames of a video covering ``duration`` s at ``fps``: frame i at t = i / fps, t < duration."""
    return max(1, int(round(duration * fps)))


def steps_to(t: float, dt: float) -> int:
    """Total integrator steps of ``dt`` (s) from t = 0 that land nearest to time ``t`` (s)."""
    return int(round(t / dt))


class VideoRecorder:
    """Writes frames of ``sim`` drawn by ``view`` in ``plotter`` to an MP4 or GIF file.

    ``frames_written`` stays correct if stepping raises ``SimulationDiverged``; the file is
    closed either way, so the frames written so far form a playable video.
    """

    def __init__(self, sim, view, plotter, path, fps: float, quality: int = 7):
        self.sim, self.view, self.plotter = sim, view, plotter
        self.path = Path(path)
        self.fps = float(fps)
        self.quality = quality
        self.frames_written = 0

    def _open(self):
        if self.path.suffix.lower() == ".gif":
            self.plotter.open_gif(str(self.path), fps=self.fps, palettesize=128)
        else:
            self.plotter.open_movie(str(self.path), framerate=self.fps, quality=self.quality,
                                    macro_block_size=MACRO_BLOCK)

    def record(self, frames: int, progress=None) -> int:
        """Write ``frames`` frames; ``progress(done, total, sim_time)`` after each.  Returns frames."""
        sim = self.sim
        start_steps = sim.steps
        self._open()
        try:
            for i in range(frames):
                # the target step count from the start, not a per-frame count: no drift
                target = start_steps + steps_to(i / self.fps, sim.dt)
                if target > sim.steps:
                    sim.step(target - sim.steps)
                self.view.update(sim.state, info_text(sim))
                self.plotter.render()  # offscreen plotters do not render by themselves
                self.plotter.write_frame()
                self.frames_written += 1
                if progress is not None:
                    progress(self.frames_written, frames, sim.time)
        finally:
            self.plotter.mwriter.close()
        return self.frames_written


def still(sim, view, plotter, at: float, path) -> None:
    """Advance ``sim`` to time ``at`` (s) and save a PNG of the picture to ``path``."""
    target = steps_to(at, sim.dt)
    if target > sim.steps:
        sim.step(target - sim.steps)
    view.update(sim.state, info_text(sim))
    plotter.render()
    plotter.screenshot(str(path))
