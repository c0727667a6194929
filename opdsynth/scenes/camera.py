"""The cameras of scenes: `default` (the render config's square at its field of view) and `opdmulti`."""

from __future__ import annotations

import math
from dataclasses import dataclass

from opdsynth.dataset.records import intrinsic_K


@dataclass(frozen=True)
class CameraSpec:
    """A pinhole camera with square pixels and the principal point at the image centre."""

    width: int  # pixels
    height: int
    fov_deg: float  # vertical field of view

    @property
    def focal_px(self) -> float:
        return float(intrinsic_K(self.height, self.width, self.fov_deg)[0, 0])


# OPDMulti's frames are 256 x 192 with fx = fy = 213.77 (its data/README.md): 48.4 by 61.7 degrees
OPDMULTI_CAMERA = CameraSpec(256, 192, math.degrees(2.0 * math.atan(96.0 / 213.77478841145833)))
CAMERAS = ("default", "opdmulti")  # default: render.size square at render.fov_deg
