"""Kinect-style sensor depth made from exact depth, after rendering: the saved depth only, never the labels.

Two ways to the same model. `noisy_depth` is the plain one: one image, its geometry and draws computed in full.
`RenderSensorDepth` is what the pipeline uses, once per render for the plain image and all its background
composites: the object's geometry (edges, incidence angles) and random fields are computed once per render on
the object's bounding box, so the object's pixels carry the same sensor depth in the plain image and in each
`+bg` image. A background's own sensor depth is drawn once per process and background (from the run seed and
its name), kept in millimetres, and moved back with the composite's shift: a few passes over 16-bit data per
variant.
"""

from __future__ import annotations

import math
import threading
import zlib
from collections import OrderedDict
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from opdsynth.dataset.writer import depth_to_mm


@dataclass(frozen=True)
class DepthNoise:
    """Kinect-style sensor depth, applied after rendering to the saved depth only.

    Axial noise: Nguyen, Izadi & Lovell 2012 ("Modeling Kinect sensor noise for improved 3D reconstruction and
    tracking", 3DIMPVT), sigma_z = 0.0012 + 0.0019 (z - 0.4)^2 + 0.0001 / sqrt(z) * theta^2 / (pi/2 - theta)^2 m,
    theta the angle between the surface normal and the ray. Quantisation: Khoshelham & Elberink 2012 ("Accuracy
    and resolution of Kinect depth data", Sensors 12:1437): depth comes from disparity d = f b / z measured in
    1/8 pixel steps, so the depth step grows with z^2 (about 7 cm at 5 m). Holes: at depth edges, where the
    projector's pattern is shadowed (a jump in disparity, so a far surface needs a larger jump in metres), at
    grazing angles (normals from the exact depth, averaged over 5 x 5 pixels within a surface), and a few isolated pixels.
    Range: no depth beyond `max_range_m` (5 m: the Kinect's maximum range in Khoshelham & Elberink 2012, and the
    range Apple gives for the LiDAR of the iPad Pro 2021 that captured OPDReal); a far background reads as
    unknown, as on those sensors.
    """

    sigma_scale: float = 1.0  # multiplies Nguyen's sigma_z
    grazing_deg: float = 78.0  # holes where theta exceeds this
    edge_disparity_px: float = 0.75  # a neighbour whose disparity (this image's f x baseline / z, pixels)
    # differs this much, or is unknown, makes a depth edge: the projector's shadow there is this wide
    edge_dropout: float = 0.6  # probability that an edge pixel is a hole
    dropout: float = 0.002  # probability of an isolated hole anywhere
    focal_px: float = 580.0  # the Kinect's IR focal length (Khoshelham & Elberink 2012)
    baseline_m: float = 0.075
    disparity_step_px: float = 0.125
    correlation_deg: float = 0.25  # the axial noise is white noise blurred by a Gaussian of this sigma (degrees
    # of view; pixels = this / (fov / height)), rescaled to unit variance: the Kinect matches 9 x 9 windows of
    # its 0.09-degree IR pixels, so neighbours within about 0.8 degrees share their error; a Gaussian of 0.3 x
    # that width has the same half-correlation distance (0: independent pixels)
    max_range_m: float = 5.0  # measured depth beyond this is a hole (0: no limit)
    keep_exact: bool = False  # also write the exact depth to depth_exact/ (--keep-exact-depth)


SMOOTH_PX = 5  # normals are averaged over this many pixels squared
MAX_THETA_RAD = math.radians(89.0)


@lru_cache(maxsize=8)
def _pixel_grid(h: int, w: int, fx: float, fy: float, cx: float, cy: float) -> tuple[np.ndarray, ...]:
    u = (np.arange(w, dtype=np.float32) - cx)[None, :]
    v = (np.arange(h, dtype=np.float32) - cy)[:, None]
    ray_norm = np.sqrt((u / fx) ** 2 + (v / fy) ** 2 + 1.0).astype(np.float32)
    return u, v, ray_norm


def incidence_cos(depth_m: np.ndarray, K: np.ndarray, edges: np.ndarray, smooth_px: int = SMOOTH_PX) -> np.ndarray:
    """Cosine of the angle between each pixel's surface normal and its viewing ray; 0 where the depth is unknown.

    For planar depth z(u, v) the normal is (-fx z_u, -fy z_v, (u - cx) z_u + (v - cy) z_v + z), whose dot
    product with the ray (x/z, y/z, 1) is z. The gradients are averaged over `smooth_px` squared pixels (so that
    millimetre steps do not read as slopes) but never across `edges`, whose own gradients are meaningless."""
    import cv2

    z = depth_m
    fx, fy, cx, cy = float(K[0, 0]), float(K[1, 1]), float(K[0, 2]), float(K[1, 2])
    u, v, ray_norm = _pixel_grid(*z.shape, fx, fy, cx, cy)
    zv, zu = np.gradient(z)
    known = z > 0
    if smooth_px > 1:
        weight = (known & ~edges).astype(np.float32)
        k = (smooth_px, smooth_px)
        norm = np.maximum(cv2.blur(weight, k), np.float32(1e-6))
        zu *= weight
        zv *= weight
        zu, zv = cv2.blur(zu, k), cv2.blur(zv, k)
        zu /= norm
        zv /= norm
    # in place from here, the same operations in the same order as n = |(fx zu, fy zv, u zu + v zv + z)|
    nz = u * zu
    nz += v * zv
    nz += z
    n = fx * zu
    n *= n
    zv *= np.float32(fy)
    zv *= zv
    n += zv
    nz *= nz
    n += nz
    np.sqrt(n, out=n)
    n *= ray_norm
    np.maximum(n, np.float32(1e-12), out=n)
    np.divide(z, n, out=n)
    np.copyto(n, np.float32(0.0), where=~known)
    return n


def depth_edges(depth_m: np.ndarray, jump_px: float, fb_px_m: float) -> np.ndarray:
    """Known pixels with a 4-neighbour that is unknown or whose disparity fb / z differs by more than
    `jump_px`. Each pair of neighbours is compared once and marks both (the unknown one is dropped at the end)."""
    known = depth_m > 0
    disparity = np.where(known, fb_px_m / np.maximum(depth_m, 1e-3), 0.0)
    unknown = ~known
    edge = np.zeros(depth_m.shape, bool)
    for a, b in (
        ((slice(None), slice(1, None)), (slice(None), slice(None, -1))),
        ((slice(1, None),), (slice(None, -1),)),
    ):
        pair = np.abs(disparity[a] - disparity[b]) > jump_px
        pair |= unknown[a]
        pair |= unknown[b]
        edge[a] |= pair
        edge[b] |= pair
    edge &= known
    return edge


def angle_term(theta_rad: np.ndarray) -> np.ndarray:
    """Nguyen's angular factor theta^2 / (pi/2 - theta)^2, theta capped at 89 degrees."""
    theta = np.minimum(theta_rad, np.float32(MAX_THETA_RAD))
    return (theta**2 / (np.float32(math.pi / 2) - theta) ** 2).astype(np.float32)


def _sigma_m(z: np.ndarray, term: np.ndarray) -> np.ndarray:
    z = np.maximum(z, np.float32(1e-3))
    c = np.float32
    return c(0.0012) + c(0.0019) * (z - c(0.4)) ** 2 + c(0.0001) / np.sqrt(z) * term


def nguyen_sigma_m(z_m: np.ndarray, theta_rad: np.ndarray) -> np.ndarray:
    """Axial standard deviation of Kinect depth, metres (Nguyen et al. 2012, eq. for sigma_z(z, theta))."""
    return _sigma_m(np.asarray(z_m, np.float32), angle_term(np.asarray(theta_rad, np.float32)))


@dataclass(frozen=True)
class DepthGeometry:
    """What the noise needs of a depth map's shape, independent of the draws."""

    edges: np.ndarray  # bool: depth edges (depth_edges)
    grazing: np.ndarray  # bool: incidence beyond DepthNoise.grazing_deg
    angle_term: np.ndarray  # float32: Nguyen's angular factor per pixel


def depth_geometry(depth_m: np.ndarray, K: np.ndarray, cfg: DepthNoise) -> DepthGeometry:
    z = depth_m.astype(np.float32, copy=False)
    # the projector's shadow at a jump is as wide, in this image's pixels, as the jump's disparity in them
    edges = depth_edges(z, cfg.edge_disparity_px, float(K[0, 0]) * cfg.baseline_m)
    cos = incidence_cos(z, K, edges)
    grazing = cos < np.float32(math.cos(math.radians(cfg.grazing_deg)))
    return DepthGeometry(edges, grazing, angle_term(np.arccos(np.clip(cos, 0.0, 1.0))))


def correlation_px(K: np.ndarray, cfg: DepthNoise) -> float:
    """`cfg.correlation_deg` in pixels of the image of intrinsics K (fy pixels per radian near the centre)."""
    return math.radians(cfg.correlation_deg) * float(K[1, 1])


def noise_fields(
    shape: tuple[int, int], rng: np.random.Generator, correlation_px: float = 0.0
) -> tuple[np.ndarray, np.ndarray]:
    """The random part of one render's sensor depth: a field of unit-variance normals (correlated over
    `correlation_px`) and a uniform one. The uniform field decides both kinds of hole: an edge pixel is a hole
    where u < edge_dropout, any pixel where u >= 1 - dropout (the same marginal probabilities as two
    independent draws)."""
    normal, uniform = rng.standard_normal(shape, dtype=np.float32), rng.random(shape, dtype=np.float32)
    if correlation_px > 0:
        import cv2

        k = 2 * math.ceil(3 * correlation_px) + 1
        g = cv2.getGaussianKernel(k, correlation_px)
        # a separable kernel's 2-D sum of squares is the square of its 1-D one: divide by its root
        normal = cv2.GaussianBlur(normal, (k, k), correlation_px, borderType=cv2.BORDER_REFLECT)
        normal *= np.float32(1.0 / float((g**2).sum()))
    return normal, uniform


def sensor_depth(
    depth_m: np.ndarray, geo: DepthGeometry, cfg: DepthNoise, normal: np.ndarray, uniform: np.ndarray
) -> np.ndarray:
    """Sensor depth of exact planar depth for given geometry and random fields (0 stays 0; holes are 0)."""
    z = depth_m.astype(np.float32, copy=False)
    holes = geo.grazing | (geo.edges & (uniform < np.float32(cfg.edge_dropout)))
    holes |= uniform >= np.float32(1.0 - cfg.dropout)
    noisy = z + normal * (np.float32(cfg.sigma_scale) * _sigma_m(z, geo.angle_term))
    if cfg.disparity_step_px > 0:
        fb_steps = np.float32(cfg.focal_px * cfg.baseline_m / cfg.disparity_step_px)  # f b in disparity steps
        steps = np.maximum(np.round(fb_steps / np.maximum(noisy, np.float32(1e-3))), np.float32(1.0))
        noisy = fb_steps / steps
    if cfg.max_range_m > 0:
        holes |= noisy > np.float32(cfg.max_range_m)
    return np.where((z > 0) & ~holes, noisy, np.float32(0.0)).astype(np.float32, copy=False)


def noisy_depth(depth_m: np.ndarray, K: np.ndarray, cfg: DepthNoise, rng: np.random.Generator) -> np.ndarray:
    """Sensor depth of one image, everything computed in full: the reference that RenderSensorDepth follows."""
    z = depth_m.astype(np.float32)
    fields = noise_fields(z.shape, rng, correlation_px(K, cfg))
    return sensor_depth(z, depth_geometry(z, K, cfg), cfg, *fields)


@dataclass(frozen=True)
class BackgroundSensorDepth:
    """A background's own sensor depth at its own depth (0 = unknown or a hole), drawn once."""

    depth_m: np.ndarray  # the background's exact depth, as loaded
    noisy_m: np.ndarray
    noisy_mm: np.ndarray  # uint16: noisy_m in millimetres, what a composite starts from
    room_mm: np.ndarray  # int32: how far each pixel may move back and stay in range (-1: unknown or a hole)


# Each background's sensor depth, once per process: keyed by the identity of its depth array (which the entry
# keeps alive, so the identity cannot be reused) and by what its draw depends on
_BG_CACHE: OrderedDict[tuple, BackgroundSensorDepth] = OrderedDict()
_BG_CACHE_SIZE = 64
_BG_LOCK = threading.Lock()


def background_sensor_depth(
    depth_m: np.ndarray, K: np.ndarray, cfg: DepthNoise, seed: int, name: str
) -> BackgroundSensorDepth:
    """The sensor depth of background `name` (its depth `depth_m`), from the stream (seed, name): the same in
    every composite that uses it, as its colour is. Cached per process (the last 64 backgrounds)."""
    key = (id(depth_m), depth_m.shape, np.asarray(K, np.float64).tobytes(), cfg, seed, name)
    with _BG_LOCK:
        hit = _BG_CACHE.get(key)
        if hit is not None and hit.depth_m is depth_m:
            _BG_CACHE.move_to_end(key)
            return hit
    rng = np.random.default_rng([seed, zlib.crc32(f"randomize.depth.background:{name}".encode())])
    noisy = noisy_depth(depth_m, K, cfg, rng)
    noisy_mm = depth_to_mm(noisy)
    far_mm = round(cfg.max_range_m * 1000.0) if cfg.max_range_m > 0 else 65535  # and the PNG's own range
    room_mm = np.where(noisy_mm > 0, far_mm - noisy_mm.astype(np.int32), -1).astype(np.int32)
    made = BackgroundSensorDepth(depth_m, noisy, noisy_mm, room_mm)
    with _BG_LOCK:
        _BG_CACHE[key] = made
        while len(_BG_CACHE) > _BG_CACHE_SIZE:
            _BG_CACHE.popitem(last=False)
    return made


def moved_back(depth_m: np.ndarray, known: np.ndarray, shift_m: float) -> np.ndarray:
    """Exact depth (a background's, or some of its pixels) moved back by `shift_m`, unknown pixels (not `known`)
    0: how render/backgrounds.py's `composite` moves a background behind the object, and how
    `RenderSensorDepth.composite_mm` reads that composite's depth at the few pixels it needs."""
    if shift_m <= 0.0:
        return depth_m
    return np.where(known, depth_m + shift_m, 0.0).astype(np.float32, copy=False)


def object_box(known: np.ndarray) -> tuple[slice, slice] | None:
    """The bounding box of the known pixels, padded by what the noise model reads around a pixel (the gradient,
    the 5 x 5 normal average, the 4-neighbour edges): the noise inside equals that of the whole image."""
    rows, cols = np.flatnonzero(known.any(axis=1)), np.flatnonzero(known.any(axis=0))
    if rows.size == 0:
        return None
    pad = SMOOTH_PX // 2 + 1
    h, w = known.shape
    return (
        slice(max(rows[0] - pad, 0), min(rows[-1] + pad + 1, h)),
        slice(max(cols[0] - pad, 0), min(cols[-1] + pad + 1, w)),
    )


class RenderSensorDepth:
    """The sensor depth of one render (`plain`, and `plain_mm` as written) and of its background composites
    (`composite_mm`, in millimetres as written).

    Object pixels: computed once, on the object's padded bounding box (`object_box`; the random fields are
    drawn for that box only), and shared by every variant; the silhouette counts as a depth edge in all of them.
    Background pixels of a composite: that background's own sensor depth (`background_sensor_depth`, drawn once
    per background), moved back by the composite's shift in whole millimetres (so, where shifted, off the
    disparity grid by the shift; within 1 mm of shifting the metres before rounding), beyond `max_range_m` a
    hole, plus the projector's shadow next to the object: a background pixel that 4-touches the object with a
    disparity drop above `edge_disparity_px` is a hole with probability `edge_dropout`."""

    def __init__(
        self,
        depth_m: np.ndarray,
        on_object: np.ndarray,
        K: np.ndarray,
        cfg: DepthNoise,
        rng: np.random.Generator,
    ):
        self.cfg, self.on_object = cfg, on_object
        z = depth_m.astype(np.float32, copy=False)
        self.plain = np.zeros(z.shape, np.float32)
        self.plain_mm = np.zeros(z.shape, np.uint16)
        box = object_box(z > 0)
        if box is not None:
            K_box = np.array(K, np.float64)
            K_box[0, 2] -= box[1].start
            K_box[1, 2] -= box[0].start
            zb = z[box]
            fields = noise_fields(zb.shape, rng, correlation_px(K, cfg))
            self.plain[box] = sensor_depth(zb, depth_geometry(zb, K_box, cfg), cfg, *fields)
            self.plain_mm[box] = depth_to_mm(self.plain[box])
        self.fb = float(K[0, 0]) * cfg.baseline_m
        self.box = object_box(on_object)  # holds the object's pixels and the ring around them
        self.ring, self.ring_object_disparity = _ring(z, on_object, self.box, self.fb)
        self.ring_dropout = rng.random(self.ring.size, dtype=np.float32) < np.float32(cfg.edge_dropout)

    def composite_mm(self, shift_m: float, background: BackgroundSensorDepth | None) -> np.ndarray:
        """Sensor depth, in millimetres, of a composite over `background` moved back by `shift_m`
        (render/backgrounds.py, `composite` and `depth_shift_m`); None: a background without depth, so only the
        object's pixels are known."""
        if background is None:
            return self.plain_mm
        shift_mm = int(round(shift_m * 1000.0))
        if shift_mm > 65535:  # moved beyond what a 16-bit PNG holds: nothing of the background is known
            out = np.zeros_like(self.plain_mm)
        else:  # 16-bit throughout; where the sum wraps, room_mm < shift_mm and the pixel is a hole
            out = background.noisy_mm + np.uint16(shift_mm)
            out *= background.room_mm >= shift_mm  # 0 where unknown, or now out of range
        if self.box is not None:  # the object's own pixels, within range already
            np.copyto(out[self.box], self.plain_mm[self.box], where=self.on_object[self.box])
        bg_ring = background.depth_m.ravel()[self.ring]
        zr = moved_back(bg_ring, bg_ring > 0, shift_m)  # the composite's exact depth there
        drop = self.ring_object_disparity - self.fb / np.maximum(zr, np.float32(1e-3))
        out.ravel()[self.ring[(zr > 0) & (drop > self.cfg.edge_disparity_px) & self.ring_dropout]] = 0
        return out


def _ring(
    z: np.ndarray, on_object: np.ndarray, box: tuple[slice, slice] | None, fb: float
) -> tuple[np.ndarray, np.ndarray]:
    """The flat indices of the pixels that 4-touch the object without being on it, and the nearest (largest)
    object disparity among each one's 4 neighbours; computed on the object's padded box (object_box of
    on_object), which holds them all."""
    import cv2

    if box is None:
        return np.zeros(0, np.intp), np.zeros(0, np.float32)
    cross = np.array([[0, 1, 0], [1, 1, 1], [0, 1, 0]], np.uint8)
    on, zb = on_object[box], z[box]
    ring = (cv2.dilate(on.astype(np.uint8), cross) > 0) & ~on
    disparity = np.where(on, np.float32(fb) / np.maximum(zb, np.float32(1e-3)), np.float32(0.0))
    rows, cols = np.nonzero(ring)
    nearest = cv2.dilate(disparity.astype(np.float32), cross)[rows, cols]
    flat = (rows + box[0].start) * z.shape[1] + (cols + box[1].start)
    return flat.astype(np.intp), nearest
