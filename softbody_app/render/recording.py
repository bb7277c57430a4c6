"""Offscreen videos and stills of a running simulation.

Simulated time and frame time are decoupled: frame ``i`` shows the state at t = i / fps (s),
reached with as many integrator steps of ``dt`` as that needs.  The step target is tracked
from the start (round(t_i / dt) steps in total), so no drift accumulates when 1/fps is not a
multiple of dt.
"""
from __future__ import annotations

import contextlib
from pathlib import Path

from ..core.errors import SimulationDiverged
from ..fileio import AtomicFile, atomic_path
from .view import info_text

#: H.264 (yuv420p) needs even frame sizes; imageio-ffmpeg would otherwise resize silently
MACRO_BLOCK = 2
VIDEO_SUFFIXES = (".mp4", ".gif")
#: ffmpeg says only what stops it at once; a file it could not finish is found by its
#: missing frame index when the recorder closes (complete_files)
FFMPEG_LOG_LEVEL = "fatal"


def frame_count(duration: float, fps: float) -> int:
    """Frames of a video covering ``duration`` s at ``fps``: frame i at t = i / fps, t < duration."""
    return max(1, int(round(duration * fps)))


def steps_to(t: float, dt: float) -> int:
    """Total integrator steps of ``dt`` (s) from t = 0 that land nearest to time ``t`` (s)."""
    return int(round(t / dt))


class VideoRecorder:
    """Writes frames of ``sim`` drawn by ``view`` in ``plotter`` to an MP4 or GIF file.

    ``frames_written`` stays correct if stepping raises ``SimulationDiverged``; the file is
    closed either way, so the frames written so far form a playable video.  The video is
    written to a temporary file beside ``path`` and renamed onto it by ``close`` (with at
    least one frame), so an old file of that name stays whole until a new one is.
    """

    def __init__(self, sim, view, plotter, path, fps: float, quality: int = 7):
        self.sim, self.view, self.plotter = sim, view, plotter
        self.path = Path(path)
        self.fps = float(fps)
        self.quality = quality
        self.frames_written = 0
        self._start_steps = sim.steps  # frame 0 is the state the simulation has now
        self._file = None

    def open(self) -> None:
        """Start the file: H.264 MP4 (even sizes) or GIF, chosen by the path's suffix (any case)."""
        # the temporary ends in the suffix lower-cased, which is what the writers accept
        self._file = AtomicFile(self.path)
        try:
            if self.path.suffix.lower() == ".gif":
                self.plotter.open_gif(self._file.temp, fps=self.fps, palettesize=128)
            else:
                # ffmpeg's own lines on a failure would come on top of the one naming the path
                self.plotter.open_movie(self._file.temp, framerate=self.fps, quality=self.quality,
                                        macro_block_size=MACRO_BLOCK, ffmpeg_log_level=FFMPEG_LOG_LEVEL)
        except BaseException:
            self._file.discard()
            raise

    _open = open  # the name the GUI's recording job first used

    def write_next_frame(self) -> None:
        """Step to frame ``frames_written``'s time, draw it and append it to the file.

        Raises ``SimulationDiverged`` (from the core) with nothing written for that frame.
        """
        sim = self.sim
        # the target step count from the start, not a per-frame count: no drift
        target = self._start_steps + steps_to(self.frames_written / self.fps, sim.dt)
        if target > sim.steps:
            sim.step(target - sim.steps)
        self.view.update(sim.state, info_text(sim))
        try:
            self.plotter.write_frame()  # renders (Plotter.update) and then grabs the pixels
        except RuntimeError as exc:  # imageio starts ffmpeg at the first frame: none found
            raise OSError(f"the video encoder could not start: {exc}") from exc
        self.frames_written += 1

    def close(self, keep: bool = True) -> None:
        """Finish the file and put it in place; the frames written so far play back.

        ``keep=False`` (a failed encoder, say) drops the new file and leaves any old one.
        Safe to call twice.
        """
        writer = getattr(self.plotter, "mwriter", None)
        finished = False
        try:
            if writer is not None:
                self.plotter.mwriter = None
                try:
                    writer.close()  # the GIF writer writes its frames only now: a full disk raises
                except BaseException:
                    _abandon(writer)
                    raise
            finished = True
        finally:
            if self._file is not None:
                if keep and finished and self.frames_written > 0:
                    self._file.commit()  # raises OSError if the file is not whole
                else:
                    self._file.discard()

    def record(self, frames: int, progress=None, should_stop=None) -> int:
        """Write ``frames`` frames; ``progress(done, total, sim_time)`` after each.  Returns frames.

        ``should_stop()`` is asked before each frame: if true, the video ends there (closed
        and playable), as it does on a divergence.  Anything else that stops it mid-frame (a
        full disk, a second Ctrl+C) leaves no new file.
        """
        self.open()
        keep = False
        try:
            while self.frames_written < frames:
                if should_stop is not None and should_stop():
                    break
                self.write_next_frame()
                if progress is not None:
                    progress(self.frames_written, frames, self.sim.time)
            keep = True
        except SimulationDiverged:  # raised before its frame was drawn: the frames so far are whole
            keep = True
            raise
        finally:
            self.close(keep)
        return self.frames_written


def _abandon(writer) -> None:
    """Drop what a writer whose close failed still holds, so that its ``__del__`` does not try
    (and fail, with a traceback) to write it again."""
    pending = getattr(getattr(writer, "instance", None), "images_to_write", None)
    if isinstance(pending, list):  # imageio's pillow plugin: the GIF's frames, held until close
        pending.clear()
    with contextlib.suppress(Exception):
        writer.close()
    writer.closed = True


def still(sim, view, plotter, at: float, path) -> None:
    """Advance ``sim`` to time ``at`` (s) and save a PNG of the picture to ``path``."""
    target = steps_to(at, sim.dt)
    if target > sim.steps:
        sim.step(target - sim.steps)
    view.update(sim.state, info_text(sim))
    plotter.render()
    with atomic_path(path) as temp:  # the PNG appears whole or not at all
        plotter.screenshot(temp)
