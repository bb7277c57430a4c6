"""One scene drawn in one PyVista plotter, updated in place every frame (pyvista only, never Qt).

The offscreen renderer (``softbody render``) and the GUI (a pyvistaqt ``QtInteractor``) both
draw through ``SceneView`` so that they show exactly the same picture.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np
import pyvista as pv

from ..core.colliders import Bowl, Plane, Sphere
from ..core.lattice import SPRING_TYPES
from . import style
from .body_fields import STRAIN_RANGE, BodyFields, speed_range
from .body_surface import BodySurface, body_color, model_bodies
from .collider_meshes import bowl_rim, collider_bounds, collider_mesh

COLOR_MODES = ("none", "strain", "speed")
#: scalar-bar titles, also the point-data array names on the surface mesh
_COLOR_TITLES = {"strain": "strain", "speed": "speed (m/s)"}
#: default viewing direction (from the focal point towards the camera) when a scene sets none
_DEFAULT_DIRECTION = np.array([0.55, 0.42, 1.0])


@dataclass
class DisplayOptions:
    surface: bool = True                 #: every body's surface mesh
    springs: frozenset = frozenset()     #: subset of {"structural", "shear", "bending"}
    particles: bool = False              #: particles as points
    color: str = "none"                  #: "none" | "strain" | "speed"
    show_text: bool = True               #: integrator, dt and simulated time overlay
    #: colour scale (low, high) of ``color``; None: strain 0..0.15, speed 0..the free-fall bound
    color_range: tuple | None = None

    def __post_init__(self):
        if self.color_range is not None:
            low, high = (float(v) for v in self.color_range)
            if not (np.isfinite(low) and np.isfinite(high) and high > low):
                raise ValueError(f"color_range: must be two numbers LOW < HIGH (got {self.color_range!r})")
            self.color_range = (low, high)
        self.springs = frozenset(self.springs)
        unknown = sorted(self.springs - set(SPRING_TYPES))
        if unknown:
            raise ValueError(f"springs: unknown type(s) {', '.join(unknown)}; "
                             f"allowed: {', '.join(SPRING_TYPES)}")
        if self.color not in COLOR_MODES:
            raise ValueError(f"color: must be one of {', '.join(COLOR_MODES)} (got {self.color!r})")


def info_text(sim) -> str:
    """The overlay line, e.g. ``"rk4  dt=0.002 s  t=1.234 s"``."""
    return f"{sim.integrator_name}  dt={sim.dt:g} s  t={sim.time:.3f} s"


def make_plotter(size=(1280, 720), anti_aliasing: bool = True) -> pv.Plotter:
    """An offscreen plotter of ``size`` (width, height) pixels with the product's look.

    ``anti_aliasing``: 4x MSAA (smooth edges; about 3x slower per frame in software OpenGL).
    """
    plotter = pv.Plotter(off_screen=True, window_size=[int(size[0]), int(size[1])])
    style.apply_style(plotter)
    if anti_aliasing:
        style.apply_anti_aliasing(plotter)
    return plotter


def _line_cells(ends: np.ndarray) -> np.ndarray:
    """VTK line connectivity ``[2, a, b, 2, a, b, ...]`` for spring end pairs (S, 2)."""
    cells = np.empty((len(ends), 3), dtype=np.int64)
    cells[:, 0] = 2
    cells[:, 1:] = ends
    return cells.ravel()


class SceneView:
    """Colliders, every body's surface and optional overlays of one model in ``plotter``.

    Each body is drawn in its own colour (``BodyInfo.color`` or the palette): a cube or box as
    its lattice faces, a mesh or sphere body as its own surface carried by the lattice (see
    ``body_surface``).  Strain and speed colouring share one colour scale over all bodies.
    ``surface`` and ``surface_actor`` are the first body's (``surfaces``, ``surface_actors``
    hold all).  Every actor is added once here (or on a colour-mode change, which replaces
    the surface actors); ``update`` only writes new points and scalars into the existing meshes.
    """

    def __init__(self, plotter, model, options: DisplayOptions | None = None, camera=None, info=None):
        self.plotter = plotter
        self.model = model
        self.camera = camera
        self.options = dataclasses.replace(options) if options is not None else DisplayOptions()
        self.fields = BodyFields(model)
        self.speed_range = speed_range(model)
        self._state = model.initial_state()
        self._text = info if info is not None else ""
        self._actors = []          # everything this view added, for remove()
        self._scalar_bar = None
        style.apply_style(plotter)  # background and lights; anti-aliasing is the plotter owner's choice

        self._add_colliders()
        x = self._state.x
        #: how each body is drawn, in scene order
        self.body_surfaces = [BodySurface(body, i) for i, body in enumerate(model_bodies(model))]
        self.surfaces = []
        for body in self.body_surfaces:
            points = body.points(x)
            mesh = pv.PolyData(points.copy(), faces=body.faces)
            mesh.point_data["Normals"] = body.vertex_normals(points)
            mesh.point_data.active_normals_name = "Normals"
            for name in _COLOR_TITLES.values():
                mesh.point_data[name] = np.zeros(len(points))
            self.surfaces.append(mesh)
        self.surface = self.surfaces[0]
        self.surface_actors = [None] * len(self.surfaces)
        self._surface_actor = None
        self._add_surface_actor()
        self._add_shadows()

        self.springs = {}
        self._spring_actors = {}
        for kind in SPRING_TYPES:
            ends = model.springs_of_type(kind)
            mesh = pv.PolyData(x.copy(), lines=_line_cells(ends)) if len(ends) else pv.PolyData(x.copy())
            self.springs[kind] = mesh
            actor = plotter.add_mesh(mesh, color=style.SPRING_COLORS[kind], line_width=1.5,
                                     lighting=False, reset_camera=False, name=f"softbody-{kind}-{id(self)}")
            self._spring_actors[kind] = actor
            self._actors.append(actor)

        self.particles = pv.PolyData(x.copy())
        self._particle_actor = plotter.add_mesh(self.particles, render_points_as_spheres=True,
                                                reset_camera=False, name=f"softbody-particles-{id(self)}",
                                                **style.PARTICLES)
        self._actors.append(self._particle_actor)

        font = max(8, int(round(plotter.window_size[1] / 45)))
        self._text_actor = plotter.add_text(self._text, position="upper_left", font_size=font,
                                            color=style.TEXT_COLOR, name=f"softbody-info-{id(self)}")
        self._actors.append(self._text_actor)

        self._add_hand()
        self.set_options(self.options)
        self.update(self._state, self._text)
        self.reset_camera()

    # --- building ---------------------------------------------------------------------
    def _add_hand(self):
        """The user's hand: the grab spring as a line to its target (a dot), and the pins as
        yellow dots; hidden until ``follow_hand`` names a simulation that has them."""
        self.hand = None  # the Simulation whose grab and pins are drawn
        zero = np.zeros((2, 3))
        self.grab_line = pv.PolyData(zero.copy(), lines=np.array([2, 0, 1]))
        self.grab_target = pv.PolyData(zero[:1].copy())
        self.pin_points = pv.PolyData(zero[:1].copy())
        self._hand_actors = []
        for name, mesh, look, spheres in (("grab", self.grab_line, style.GRAB_LINE, False),
                                          ("target", self.grab_target, style.GRAB_TARGET, True),
                                          ("pins", self.pin_points, style.PINS, True)):
            actor = self.plotter.add_mesh(mesh, lighting=False, reset_camera=False,
                                          render_points_as_spheres=spheres,
                                          name=f"softbody-hand-{name}-{id(self)}", **look)
            actor.SetVisibility(False)
            actor.SetPickable(False)
            self._hand_actors.append(actor)
            self._actors.append(actor)

    @property
    def surface_actor(self):
        """The actor of the first body's surface."""
        return self._surface_actor

    def body_actors(self) -> list:
        """The visible actors drawing the bodies (surfaces, particles, springs): what the hand
        can pick, whichever of them the display options show."""
        actors = [*self.surface_actors, self._particle_actor, *self._spring_actors.values()]
        return [a for a in actors if a is not None and a.GetVisibility()]

    def body_of_actor(self, actor) -> int | None:
        """Index of the body whose surface ``actor`` draws (None for any other actor)."""
        for i, mine in enumerate(self.surface_actors):
            if mine is actor:
                return i
        return None

    def follow_hand(self, sim) -> None:
        """Draw ``sim``'s grab spring and pins at every ``update`` (None: draw none)."""
        self.hand = sim
        self._update_hand(self._state.x)

    def _update_hand(self, x):
        line, target, pins = self._hand_actors
        sim = self.hand
        spring = None if sim is None else sim.grab_spring
        if spring is not None:
            self.grab_line.points[:] = spring.line_ends(x)
            self.grab_line.Modified()
            self.grab_target.points[:] = spring.position[None, :]
            self.grab_target.Modified()
        line.SetVisibility(spring is not None)
        target.SetVisibility(spring is not None)
        index = None if sim is None else sim.pins.index
        if index is not None and index.size:
            if self.pin_points.n_points != index.size:
                self.pin_points.deep_copy(pv.PolyData(x[index].copy()))
            else:
                self.pin_points.points[:] = x[index]
            self.pin_points.Modified()
        pins.SetVisibility(index is not None and index.size > 0)

    def _add_colliders(self):
        self.collider_meshes = []  # (physics collider, drawn mesh) pairs
        self.collider_actors = []  # every actor drawing a collider (faces, grid lines, rim)
        for i, collider in enumerate(self.model.colliders):
            mesh = collider_mesh(collider)
            self.collider_meshes.append((collider, mesh))
            name = f"softbody-collider{i}-{id(self)}"
            if isinstance(collider, Plane):
                actors = [self.plotter.add_mesh(mesh, reset_camera=False, name=name, **style.PLANE),
                          self.plotter.add_mesh(mesh.extract_all_edges(), reset_camera=False,
                                                name=name + "-grid", lighting=False, **style.PLANE_GRID)]
                # the grid sits on the plane; polygon offset keeps it from z-fighting the faces
                actors[0].mapper.SetResolveCoincidentTopologyToPolygonOffset()
            elif isinstance(collider, Sphere):
                actors = [self.plotter.add_mesh(mesh, reset_camera=False, name=name, smooth_shading=True,
                                                **style.SPHERE)]
            elif isinstance(collider, Bowl):
                # front faces are the outside of the near wall: culling them opens a window onto
                # the cube inside from any viewpoint, while the far wall's inside stays drawn
                actors = [self.plotter.add_mesh(mesh, reset_camera=False, name=name, smooth_shading=True,
                                                culling="front", **style.BOWL),
                          self.plotter.add_mesh(bowl_rim(collider), reset_camera=False, name=name + "-rim",
                                                lighting=False, **style.BOWL_RIM)]
            else:
                raise TypeError(f"cannot draw collider {collider!r}")
            self._actors.extend(actors)
            self.collider_actors.extend(actors)

    def _add_surface_actor(self):
        """(Re)create every body's surface actor for the current colour mode."""
        for old in self.surface_actors:
            if old is not None:
                self._discard(old)
        if self._scalar_bar is not None:
            self.plotter.remove_scalar_bar(self._scalar_bar)
            self._scalar_bar = None
        mode = self.options.color
        for i, mesh in enumerate(self.surfaces):
            # the first body keeps the one-body name, so that single-cube scenes are unchanged
            name = f"softbody-surface-{id(self)}" if i == 0 else f"softbody-surface{i}-{id(self)}"
            body = self.body_surfaces[i].body
            if mode == "none":
                look = dict(style.JELLY, color=body_color(body, i))
                actor = self.plotter.add_mesh(mesh, reset_camera=False, name=name, **look)
            else:
                title = _COLOR_TITLES[mode]
                clim = self.options.color_range or (STRAIN_RANGE if mode == "strain" else self.speed_range)
                material = {k: v for k, v in style.JELLY.items() if k != "color"}
                # one colour scale for all bodies: the first draws the bar, the others share it
                bar = dict(scalar_bar_args=self._bar_args(title)) if i == 0 else dict(show_scalar_bar=False)
                actor = self.plotter.add_mesh(mesh, scalars=title, clim=clim, cmap=style.COLORMAP[mode],
                                              reset_camera=False, name=name, **bar, **material)
                if i == 0:
                    self._scalar_bar = title
            actor.prop.interpolation = "phong"  # uses our per-vertex normals: smooth jelly
            self.surface_actors[i] = actor
            self._actors.append(actor)
            actor.SetVisibility(self.options.surface)
        self._surface_actor = self.surface_actors[0]

    def _bar_args(self, title):
        return dict(title=title, color=style.TEXT_COLOR, vertical=True, position_x=0.86,
                    position_y=0.15, width=0.06, height=0.7, fmt="%.2g",
                    title_font_size=max(8, int(self.plotter.window_size[1] / 36)),
                    label_font_size=max(8, int(self.plotter.window_size[1] / 45)))

    def _add_shadows(self):
        """A soft-edged cue of height: each body's surface flattened onto each plane collider.

        Shadow maps cost ~0.6 s a frame in software OpenGL; this is one flat mesh per plane and
        body, updated in place, whose colour fades from dark at contact to the plane's colour as
        the body rises (so it also shows where a falling body will land).
        """
        self._shadows = []          # (plane, mesh, actor)
        self._shadow_bodies = []    # index of the body each shadow is cast by
        for i, (collider, _mesh) in enumerate(self.collider_meshes):
            if not isinstance(collider, Plane):
                continue
            for b, surface in enumerate(self.surfaces):
                mesh = pv.PolyData(surface.points.copy(), faces=self.body_surfaces[b].faces)
                name = f"softbody-shadow{i}-{id(self)}" if b == 0 else f"softbody-shadow{i}-{b}-{id(self)}"
                actor = self.plotter.add_mesh(mesh, lighting=False, reset_camera=False,
                                              name=name, color=style.SHADOW)
                self._shadows.append((collider, mesh, actor))
                self._shadow_bodies.append(b)
                self._actors.append(actor)

    def _update_shadows(self, body_points):
        plane_rgb = np.array(pv.Color(style.PLANE["color"]).float_rgb)
        dark_rgb = np.array(pv.Color(style.SHADOW).float_rgb)
        for (plane, mesh, actor), b in zip(self._shadows, self._shadow_bodies):
            points = body_points[b]
            phi = plane.signed_distance(points)
            normal = np.asarray(plane.normal)
            # onto the plane, lifted a little so that the plane's faces do not hide it
            # each body's shadow a little higher than the last: overlapping shadows of two
            # bodies would z-fight at the same height
            lift = style.SHADOW_LIFT * (1.0 + 0.25 * b)
            mesh.points[:] = points - (phi - lift)[:, None] * normal
            mesh.Modified()
            fade = np.exp(-max(float(phi.min()), 0.0) / style.SHADOW_FADE)
            actor.prop.color = tuple(plane_rgb + fade * (dark_rgb - plane_rgb))

    def _discard(self, actor):
        self.plotter.remove_actor(actor, reset_camera=False, render=False)
        self._actors.remove(actor)

    # --- per frame --------------------------------------------------------------------
    def update(self, state, text: str | None = None):
        """Write ``state`` (positions m, velocities m/s) into the meshes in place."""
        self._state = state
        x = state.x
        o = self.options
        if o.surface:
            field = None
            if o.color == "strain":
                field = self.fields.strain(x)
            elif o.color == "speed":
                field = self.fields.speed(state.v)
            body_points = []
            for body, mesh in zip(self.body_surfaces, self.surfaces):
                points = body.points(x)
                mesh.points[:] = points
                mesh.point_data["Normals"][:] = body.vertex_normals(points)
                if field is not None:
                    mesh.point_data[_COLOR_TITLES[o.color]][:] = body.values(field)
                mesh.Modified()
                body_points.append(points)
            self._update_shadows(body_points)
        for kind in o.springs:
            self.springs[kind].points[:] = x
            self.springs[kind].Modified()
        if o.particles:
            self.particles.points[:] = x
            self.particles.Modified()
        if self.hand is not None:
            self._update_hand(x)
        if text is not None:
            self._text = text
            self._text_actor.set_text("upper_left", text)
        # the cube moves: keep it inside the near/far clipping planes without moving the camera
        self.plotter.renderer.ResetCameraClippingRange()

    def set_options(self, options: DisplayOptions):
        """Show/hide overlays and switch colour mode; the actor set stays the same size."""
        options = dataclasses.replace(options)  # validates, and later edits by the caller don't leak in
        recolor = (options.color, options.color_range) != (self.options.color, self.options.color_range)
        self.options = options
        if recolor:
            self._add_surface_actor()
        for actor in self.surface_actors:
            actor.SetVisibility(options.surface)
        for _plane, _mesh, actor in self._shadows:
            actor.SetVisibility(options.surface)
        for kind, actor in self._spring_actors.items():
            actor.SetVisibility(kind in options.springs)
        self._particle_actor.SetVisibility(options.particles)
        self._text_actor.SetVisibility(options.show_text)
        self.update(self._state)  # newly shown parts get the current state

    def reset_camera(self):
        """Use the scene's camera fields where set; frame the action for the rest."""
        bounds = self.action_bounds()
        center = bounds.mean(axis=0)
        cam = self.camera
        focal = np.asarray(cam.focal_point, float) if cam is not None and cam.focal_point is not None else center
        g = np.asarray(self.model.gravity, float)
        up = -g if cam is None or cam.view_up is None else np.asarray(cam.view_up, float)
        # a unit vector: pyvista refuses an up shorter than 1e-8 (the scene allows 1e-150), and
        # |g| of [1e300, 1e300, 0] overflows; scaling by the largest component first avoids both
        largest = float(np.abs(up).max())
        up = up / largest / np.linalg.norm(up / largest) if largest > 0 else np.array([0.0, 1.0, 0.0])
        if cam is not None and cam.position is not None:
            position = np.asarray(cam.position, float)
        else:
            radius = 0.5 * np.linalg.norm(bounds[1] - bounds[0]) + np.linalg.norm(focal - center)
            half_angle = np.radians(self.plotter.camera.view_angle / 2.0)
            direction = _DEFAULT_DIRECTION / np.linalg.norm(_DEFAULT_DIRECTION)
            position = focal + direction * (1.1 * radius / np.sin(half_angle))
        self.plotter.camera_position = [tuple(position), tuple(focal), tuple(up)]
        self.plotter.renderer.ResetCameraClippingRange()

    def action_bounds(self) -> np.ndarray:
        """Box (2, 3) m holding the bodies at rest (particles and drawn surfaces) and the
        collider parts they will meet."""
        x = np.asarray(self.model.rest_positions)
        boxes = [np.array([x.min(axis=0), x.max(axis=0)])]
        for body in self.body_surfaces:
            if body.embedded:  # a drawn mesh may reach past its outer particles
                p = body.points(x)
                boxes.append(np.array([p.min(axis=0), p.max(axis=0)]))
        boxes += [collider_bounds(c, x) for c in self.model.colliders]
        boxes = np.array(boxes)
        return np.array([boxes[:, 0].min(axis=0), boxes[:, 1].max(axis=0)])

    def remove(self):
        """Remove every actor this view added (the GUI calls this before swapping models)."""
        if self._scalar_bar is not None:
            self.plotter.remove_scalar_bar(self._scalar_bar)
            self._scalar_bar = None
        for actor in list(self._actors):
            self._discard(actor)
        self._surface_actor = None
        self.surface_actors = [None] * len(self.surfaces)
