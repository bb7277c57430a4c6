"""Layering: the physics core (and the CLI's parser) load no Qt, pyvista, vtk or matplotlib."""
from __future__ import annotations

import json
import subprocess
import sys

FORBIDDEN = ("PySide6", "shiboken6", "PyQt5", "PyQt6", "pyvista", "pyvistaqt", "vtk", "vtkmodules",
             "matplotlib", "imageio")


def loaded_modules(code: str) -> list:
    """Run ``code`` in a fresh interpreter and return the names in its sys.modules."""
    script = code + "\nimport json, sys\nprint(json.dumps(sorted(sys.modules)))\n"
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    return json.loads(result.stdout.strip().splitlines()[-1])


def offenders(modules):
    return [m for m in modules if m.split(".")[0] in FORBIDDEN
            or m.startswith(("softbody_app.render", "softbody_app.gui"))]


def test_core_import_and_stepping_loads_no_gui_or_rendering_module():
    modules = loaded_modules(
        "import numpy as np\n"
        "from softbody_app.core import Simulation, load_preset\n"
        "sim = Simulation.from_scene(load_preset('plane').with_values({'body.n': 3}))\n"
        "sim.step(3)\n"
        "assert np.isfinite(sim.state.x).all() and sim.time > 0\n"
        "sim.energies(); sim.max_penetration()\n")
    assert "softbody_app.core.simulation" in modules      # the core really ran
    assert offenders(modules) == []


def test_cli_parser_builds_without_gui_or_rendering_modules():
    """``softbody --help`` and ``softbody simulate`` must not pay for Qt or VTK (imports go inside run())."""
    modules = loaded_modules("from softbody_app.cli.main import build_parser\nbuild_parser()\n")
    assert "softbody_app.cli.simulate_command" in modules
    assert offenders(modules) == []
