"""A render's looks (--randomize): light, materials and environment map, drawn per render (pure: from the seed,
the task's id (a model or a scene) and the render's stem) and set in full before it; objects and scenes alike.
Camera effects and depth noise are per written image: render/image_layers.py."""

from __future__ import annotations

from dataclasses import dataclass

from opdsynth.render.randomize import draw_environment, draw_light, draw_materials


@dataclass(frozen=True)
class Looks:
    """One render's drawn looks (render/randomize.py); None for what is not randomised."""

    light: object = None
    materials: tuple | None = None
    environment: str | None = None  # the map's name; None: no map


def render_order(looks: list[Looks], first: str | None = None) -> list[int]:
    """The plan's items grouped by environment map, the map `first` (the one set now) first, in plan order
    within a map (so also by articulation state): on lavapipe a change of map costs about a third of a render
    (docs/realism.md, Cost), so an object pays at most one per map it draws."""
    return sorted(range(len(looks)), key=lambda i: (looks[i].environment != first, looks[i].environment or "", i))


def current_environment(renderer, rz) -> str | None:
    """The name of the environment map the renderer has set now (None: none, or randomisation without maps)."""
    if rz.environment is None:
        return None
    maps = renderer.environment_maps(rz.environment.folder)
    return next((n for n, m in maps.items() if str(m.ktx) == renderer.environment_ktx), None)


def draw_looks(rz, renderer, seed: int, task_id: int, stem: str, lights: int) -> Looks:
    """One render's light, materials and environment map, drawn (pure: from the seed, the task's id (a model or
    a scene) and the render's stem) for `renderer`'s links and maps; objects and scenes alike."""
    if not rz.enabled:
        return Looks()
    env = light = materials = None
    if rz.environment is not None:
        maps = renderer.environment_maps(rz.environment.folder)
        env = draw_environment(rz.environment, seed, task_id, stem, sorted(maps))
    if rz.light is not None:
        light = draw_light(rz.light, seed, task_id, stem, lights)
    if rz.materials is not None:
        materials = draw_materials(rz.materials, seed, task_id, stem, renderer.link_names)
    return Looks(light, materials, env)


def set_looks(renderer, rz, looks: Looks) -> None:
    """Set a render's drawn looks in full. Nothing is set without randomisation: today's pictures, byte for
    byte."""
    if rz.environment is not None:
        maps = renderer.environment_maps(rz.environment.folder)
        renderer.set_environment_map(None if looks.environment is None else maps[looks.environment])
    else:
        renderer.set_environment_map(None)  # free when none is set
    if looks.light is not None:
        renderer.set_light_draw(looks.light)
    if looks.materials is not None:
        renderer.set_material_draws(looks.materials)
