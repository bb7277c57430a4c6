"""Mesh bodies: read a closed surface (STL, OBJ, PLY, VTK, VTP), fill it with a lattice.

Above the core (uses pyvista, never Qt).  ``read_mesh`` and ``fill_lattice`` are the parts;
``mesh_reader`` is what the core's model builder calls for a ``shape = "mesh"`` body.
"""
from .fill import fill_lattice
from .surface import MESH_SUFFIXES, read_mesh

__all__ = ["MESH_SUFFIXES", "fill_lattice", "read_mesh"]
