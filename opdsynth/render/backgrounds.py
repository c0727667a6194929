"""Backgrounds: load colour (+ optional depth) pairs, composite, and make the bundled RGB-D rooms.

A background folder holds `<name>.png` (colour) and optionally `<name>_d.png` (uint16 depth, millimetres).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import cv2
import numpy as np

from opdsynth.render.depth_noise import moved_back

BUNDLED_DIR = Path(__file__).resolve().parents[2] / "backgrounds"


@dataclass(frozen=True)
class Background:
    name: str
    rgb: np.ndarray  # size x size x 3 uint8
    depth_m: np.ndarray | None  # size x size float32, 0 = unknown

    @cached_property
    def known(self) -> np.ndarray | None:
        """Where the depth is known; computed once per background, not per composite."""
        return None if self.depth_m is None else self.depth_m > 0

    @cached_property
    def nearest_known_m(self) -> float | None:
        if self.known is None or not self.known.any():
            return None
        return float(self.depth_m[self.known].min())


def _fit(img: np.ndarray, size: int, interpolation) -> np.ndarray:
    """Centre-crop to a square and resize."""
    h, w = img.shape[:2]
    s = min(h, w)
    y0, x0 = (h - s) // 2, (w - s) // 2
    return cv2.resize(img[y0 : y0 + s, x0 : x0 + s], (size, size), interpolation=interpolation)


def load_backgrounds(folder: Path | None, size: int) -> list[Background]:
    folder = Path(folder) if folder else BUNDLED_DIR
    if not folder.is_dir():
        raise ValueError(f"backgrounds folder {folder} does not exist")
    out = []
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() not in (".png", ".jpg", ".jpeg") or path.stem.endswith("_d"):
            continue
        bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ValueError(f"background {path}: not a readable image")
        rgb = _fit(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), size, cv2.INTER_AREA)
        depth = None
        dpath = path.with_name(path.stem + "_d.png")
        if dpath.is_file():
            d = cv2.imread(str(dpath), cv2.IMREAD_UNCHANGED)
            if d is None or d.dtype != np.uint16 or d.ndim != 2:
                raise ValueError(f"background depth {dpath}: expected a single-channel uint16 PNG (millimetres)")
            depth = _fit(d, size, cv2.INTER_NEAREST).astype(np.float32) / 1000.0
        out.append(Background(path.stem, rgb, depth))
    if not out:
        raise ValueError(f"backgrounds folder {folder} holds no .png/.jpg images")
    return out


def composite(
    rgb: np.ndarray,
    depth_m: np.ndarray,
    on_object: np.ndarray,
    bg: Background,
    margin_m: float = 0.1,
    object_far_m: float | None = None,
    with_depth: bool = True,
) -> tuple[np.ndarray, np.ndarray | None]:
    """The object's pixels over the background; depth: the object's where it is, the background's elsewhere.

    The background depth is shifted back as a whole, where needed, so that none of it is in front of the object.
    `object_far_m`, the object's farthest depth, may be given by a caller compositing one frame many times;
    `with_depth=False` (a caller that writes sensor depth only) skips the exact depth: (rgb, None).
    """
    if rgb.shape != bg.rgb.shape or rgb.dtype != bg.rgb.dtype:  # cv2.copyTo would zero a mismatched target
        raise ValueError(
            f"background {bg.name}: {bg.rgb.dtype} {bg.rgb.shape}, the render is {rgb.dtype} {rgb.shape} "
            "(load_backgrounds(folder, size) fits them to the render's size)"
        )
    mask = cv_mask(on_object)
    out_rgb = cv2.copyTo(rgb, mask, bg.rgb.copy())
    if not with_depth:
        return out_rgb, None
    if bg.depth_m is None:
        return out_rgb, depth_m
    bg_depth = moved_back(bg.depth_m, bg.known, depth_shift_m(depth_m, on_object, bg, margin_m, object_far_m))
    if depth_m.dtype == bg_depth.dtype == np.float32 and depth_m.shape == bg_depth.shape:
        return out_rgb, cv2.copyTo(depth_m, mask, bg_depth.copy() if bg_depth is bg.depth_m else bg_depth)
    return out_rgb, np.where(on_object, depth_m, bg_depth).astype(np.float32)


def cv_mask(where: np.ndarray) -> np.ndarray:
    """A boolean H x W array as the uint8 mask cv2 takes (a view: bool is a byte of 0 or 1). cv2.copyTo with it
    is the same as numpy.where, and 20-40x faster for an H x W x 3 image, whose mask numpy broadcasts."""
    return np.ascontiguousarray(where, dtype=np.bool_).view(np.uint8)


def depth_shift_m(
    depth_m: np.ndarray,
    on_object: np.ndarray,
    bg: Background,
    margin_m: float = 0.1,
    object_far_m: float | None = None,
) -> float:
    """How far `composite` moves the background's depth back: so that its nearest known pixel is `margin_m`
    behind the object's farthest (0 when it is already, or nothing is known)."""
    if bg.depth_m is None or bg.nearest_known_m is None or not on_object.any():
        return 0.0
    far = float(depth_m[on_object].max()) if object_far_m is None else object_far_m
    return max(0.0, far + margin_m - bg.nearest_known_m)


def make_room_backgrounds(out_dir: Path, count: int = 12, seed: int = 0, size: int = 512) -> list[Path]:
    """Render indoor rooms built from boxes with SAPIEN, from 'straight ahead' and 'downward tilt' cameras."""
    import sapien

    from opdsynth.render.plan import look_at_T_world_cam
    from opdsynth.render.sapien_renderer import entity_pose_from_T_world_cam

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    scene = sapien.Scene()
    cam = scene.add_camera("bg", size, size, math.radians(60), 0.05, 50.0)
    written = []
    for i in range(count):
        rng = np.random.default_rng([seed, i])
        actors = []
        W, D, H = rng.uniform(3.5, 6.0), rng.uniform(3.5, 6.0), rng.uniform(2.4, 3.0)

        def box(center, half, color, actors=actors, rng=rng):
            b = scene.create_actor_builder()
            mat = sapien.render.RenderMaterial(base_color=[*color, 1.0], roughness=float(rng.uniform(0.4, 0.9)))
            b.add_box_visual(half_size=list(half), material=mat)
            a = b.build_static()
            a.set_pose(sapien.Pose(list(center)))
            actors.append(a)

        wall = rng.uniform(0.45, 0.95, 3)
        floor = rng.uniform(0.2, 0.6, 3) * np.array([1.0, 0.85, 0.7])
        box((0, 0, -0.05), (W, D, 0.05), floor)
        box((0, 0, H + 0.05), (W, D, 0.05), wall * 0.95)
        box((W / 2 + 0.05, 0, H / 2), (0.05, D, H), wall)
        box((-W / 2 - 0.05, 0, H / 2), (0.05, D, H), wall * rng.uniform(0.85, 1.0))
        box((0, D / 2 + 0.05, H / 2), (W, 0.05, H), wall * rng.uniform(0.8, 1.0))
        box((0, -D / 2 - 0.05, H / 2), (W, 0.05, H), wall * rng.uniform(0.8, 1.0))
        for _ in range(int(rng.integers(4, 9))):  # furniture, rugs, frames
            half = rng.uniform([0.2, 0.2, 0.02], [0.9, 0.6, 0.6])
            cx, cy = rng.uniform(-W / 2 + half[0], W / 2 - half[0]), rng.uniform(-D / 2 + half[1], D / 2 - half[1])
            on_wall = rng.random() < 0.3
            cz = rng.uniform(1.0, 2.0) if on_wall else half[2]
            if on_wall:
                cx, half = W / 2 - 0.03, np.array([0.02, half[1], half[1] * 0.7])
            box((cx, cy, cz), half, rng.uniform(0.1, 0.9, 3))
        scene.set_ambient_light([0.45, 0.45, 0.45])
        lights = [
            scene.add_point_light([0, 0, H - 0.3], [2.0, 2.0, 2.0]),
            scene.add_directional_light([0.3, 0.2, -1], [0.5, 0.5, 0.5]),
        ]
        tilt = i % 2 == 1  # alternate 'straight ahead' and 'downward tilt'
        eye = np.array([-W / 2 + 0.4, rng.uniform(-0.5, 0.5), rng.uniform(1.3, 1.7)])
        target = eye + np.array([1.0, rng.uniform(-0.4, 0.4), -0.6 if tilt else 0.0])
        cam.set_entity_pose(sapien.Pose(entity_pose_from_T_world_cam(look_at_T_world_cam(eye, target))))
        scene.update_render()
        cam.take_picture()
        rgb = (np.clip(cam.get_picture("Color")[..., :3], 0, 1) * 255).round().astype(np.uint8)
        pos = cam.get_picture("Position")
        depth_mm = np.clip(np.where(pos[..., 3] < 1, -pos[..., 2], 0) * 1000, 0, 65535).round().astype(np.uint16)
        name = f"room_{i:02d}_{'tilt' if tilt else 'ahead'}"
        cv2.imwrite(str(out_dir / f"{name}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        cv2.imwrite(str(out_dir / f"{name}_d.png"), depth_mm)
        written.append(out_dir / f"{name}.png")
        for a in actors:
            scene.remove_actor(a)
        for lt in lights:
            scene.remove_light(lt)
    return written
