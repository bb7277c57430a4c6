"""The product's look: colours, materials, lights and background, applied to any plotter."""
from __future__ import annotations

import pyvista as pv

BACKGROUND_BOTTOM = "#f7f8fa"   # light, so the jelly and shadows of the lighting read clearly
BACKGROUND_TOP = "#c9d6e6"
TEXT_COLOR = "#2b2f36"

JELLY = dict(color="#e0474c", specular=0.5, specular_power=30.0, ambient=0.28, diffuse=0.8)
PLANE = dict(color="#dfe3e8", ambient=0.45, diffuse=0.55, specular=0.0)
PLANE_GRID = dict(color="#9aa4b1", line_width=1.0)
SHADOW = "#8c939d"              # the cube's shadow on a plane at contact
SHADOW_LIFT = 0.02              # m above the plane, against z-fighting
SHADOW_FADE = 6.0               # m: the shadow fades to the plane's colour as exp(-height / FADE)
SPHERE = dict(color="#7fa7c9", specular=0.3, specular_power=20.0, ambient=0.2, diffuse=0.8)
BOWL = dict(color="#9cc3a4", specular=0.2, specular_power=15.0, ambient=0.3, diffuse=0.7)
BOWL_RIM = dict(color="#4f7a58", line_width=2.0)
SPRING_COLORS = {"structural": "#1f5fbf", "shear": "#e08a00", "bending": "#2e9e4a"}
PARTICLES = dict(color="#222222", point_size=5.0)
COLORMAP = {"strain": "plasma", "speed": "viridis"}


def apply_style(plotter) -> None:
    """Background and lights; idempotent, so calling it twice changes nothing."""
    plotter.set_background(BACKGROUND_BOTTOM, top=BACKGROUND_TOP)
    plotter.remove_all_lights()
    # a warm key light from the upper front right, a cool fill from the left, a rim light from behind
    plotter.add_light(pv.Light(position=(1.0, 1.6, 1.2), focal_point=(0, 0, 0), intensity=0.75,
                               light_type="camera light"))
    plotter.add_light(pv.Light(position=(-1.2, 0.5, 0.8), focal_point=(0, 0, 0), intensity=0.5,
                               color="#e8f0ff", light_type="camera light"))
    plotter.add_light(pv.Light(position=(0.0, 1.0, -1.5), focal_point=(0, 0, 0), intensity=0.25,
                               light_type="camera light"))
    plotter.add_light(pv.Light(light_type="headlight", intensity=0.2))


def apply_anti_aliasing(plotter) -> None:
    """4x MSAA: FXAA is not supported by VTK's EGL/OSMesa builds and SSAA costs ~5x a plain frame.

    In software OpenGL (llvmpipe) MSAA triples the time of a 1280x720 frame (about 80 -> 250 ms
    here), so callers decide; on a GPU it is nearly free.
    """
    plotter.enable_anti_aliasing("msaa", multi_samples=4)
# the user's hand (grab spring, its target, pinned particles): dark, to read on the red jelly
GRAB_LINE = dict(color="#1b1f27", line_width=3.0)
GRAB_TARGET = dict(color="#1b1f27", point_size=11.0)
PINS = dict(color="#f2c230", point_size=12.0)
