"""One writer of an image and its layers, for objects and scenes alike: the colour image as the camera saw it
(camera effects, --randomize), the exact depth and the sensor depth, and the image's `opdsynth.randomization`
record. A task makes one `ImageLayers` (its looks settings, its seed and id, which key every per-image draw, the
intrinsics, the PNG level) and calls `write_image` once per written image: objects for the plain render and each
background composite (render/pipeline.py), scenes for each render (scenes/pipeline.py).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from opdsynth import faults
from opdsynth.dataset.writer import (
    CAMERA_RGB_ROW_FILTER,
    DatasetPaths,
    write_depth_png,
    write_rgb_png,
    write_sensor_depth_png,
)
from opdsynth.render.camera_effects import CameraLook, draw_camera_effects, with_camera
from opdsynth.render.depth_noise import RenderSensorDepth
from opdsynth.render.looks import Looks
from opdsynth.render.randomize import RandomizeConfig, depth_rng, randomization_record


@dataclass(frozen=True, eq=False)
class ImageLayers:
    """How one task writes its images."""

    randomize: RandomizeConfig  # what is randomised (a scene's has no environment map)
    seed: int
    task_id: int  # the model id of an object, the scene id of a scene: the key of every per-image draw
    K: np.ndarray  # 3 x 3 intrinsics of the written images
    compression: int  # PNG level

    @property
    def camera(self) -> CameraLook | None:
        rz = self.randomize
        return None if rz.camera is None else CameraLook(rz.camera, self.seed, self.task_id)

    @property
    def keeps_exact_depth(self) -> bool:
        """Whether the exact depth is written: always without sensor noise (in depth/), else if kept."""
        return self.randomize.depth is None or self.randomize.depth.keep_exact

    def sensor_depth(
        self, depth_m: np.ndarray, on_object: np.ndarray, render_stem: str
    ) -> RenderSensorDepth | None:
        """The sensor depth of one render (render/depth_noise.py), drawn from the render's own stream; None
        without depth noise."""
        noise = self.randomize.depth
        if noise is None:
            return None
        return RenderSensorDepth(
            depth_m, on_object, self.K, noise, depth_rng(self.seed, self.task_id, render_stem)
        )


def write_image(
    paths: DatasetPaths,
    split: str,
    stem: str,
    rgb: np.ndarray,
    depth_m: np.ndarray | None,
    layers: ImageLayers,
    sensor_mm: np.ndarray | None = None,
) -> np.ndarray:
    """Write one image: its colour as the camera saw it, and its depth (without depth noise the exact depth in
    depth/; with it `sensor_mm` in depth/ and the exact depth in depth_exact/ when kept). The written pixels."""
    camera = layers.camera
    rgb = with_camera(camera, rgb, stem)
    row_filter = "none" if camera is None else CAMERA_RGB_ROW_FILTER
    write_rgb_png(paths.image(split, stem), rgb, layers.compression, row_filter)
    faults.image_written()
    noise = layers.randomize.depth
    if noise is None:
        write_depth_png(paths.depth(stem), depth_m, layers.compression)
        return rgb
    if noise.keep_exact:
        write_depth_png(paths.depth_exact(stem), depth_m, layers.compression)
    write_sensor_depth_png(paths.depth(stem), sensor_mm, layers.compression)
    return rgb


def image_randomization(layers: ImageLayers, looks: Looks, name: str, render_stem: str) -> dict:
    """What was drawn for one written image (`opdsynth.randomization`): its render's looks, its own camera
    draw, where its exact depth went; `render_stem` names the render whose depth noise it shares."""
    rz = layers.randomize
    exact = f"{name}_d.png" if rz.depth is not None and rz.depth.keep_exact else None
    camera = None if rz.camera is None else draw_camera_effects(rz.camera, layers.seed, layers.task_id, name)
    return randomization_record(rz, looks.light, looks.materials, exact, render_stem, looks.environment, camera)
