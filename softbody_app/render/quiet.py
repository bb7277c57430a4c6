"""Keep VTK's informational warnings off the command line's stderr (which carries the progress bar)."""
from __future__ import annotations


def quiet_vtk() -> None:
    """Show only VTK errors: e.g. "bad X server connection" is a warning that VTK then handles by
    falling back to offscreen EGL, which is exactly what a headless render wants."""
    from vtkmodules.vtkCommonCore import vtkLogger, vtkObject

    vtkLogger.SetStderrVerbosity(vtkLogger.VERBOSITY_ERROR)
    vtkObject.GlobalWarningDisplayOff()
