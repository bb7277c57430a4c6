"""Mesh bodies: read a closed surface (STL, OBJ, PLY, VTK, VTP), fill it with a lattice.

Above the core (uses pyvista, never Qt).  ``read_mesh`` and ``fill_lattice`` are the parts;
``mesh_reader`` is what the core's model builder calls for a ``shape = "mesh"`` body: importing
this package installs it as the core's default (``core.bodies.set_default_mesh_reader``).
Importing it is cheap: pyvista is loaded only when a file is read.
"""
from ..core.bodies import set_default_mesh_reader
from .fill import fill_lattice
from .reader import mesh_extent, mesh_reader
from .surface import MESH_SUFFIXES, read_mesh

set_default_mesh_reader(mesh_reader, mesh_extent)

__all__ = ["MESH_SUFFIXES", "fill_lattice", "mesh_reader", "read_mesh"]
