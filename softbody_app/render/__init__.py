"""Drawing of a scene with PyVista (VTK); shared by ``softbody render`` and the GUI.  Never imports Qt."""
from .. import meshes as _meshes  # noqa: F401  installs the mesh-body reader for the GUI and renders
from .view import DisplayOptions, SceneView, info_text, make_plotter

__all__ = ["DisplayOptions", "SceneView", "info_text", "make_plotter"]
