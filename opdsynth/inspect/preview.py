"""`opdsynth preview`: a contact sheet of a split, like OPD's qualitative figure.

Each tile is one image with its part masks tinted by label, each motion axis as an arrow and the label and
motion type as a tag. With predictions a tile pair shows the ground truth beside the prediction, whose
arrow is green within 5 degrees of the matched truth, orange within 10, red beyond.
"""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
from PIL import Image, ImageDraw, ImageFont

from opdsynth.dataset.reader import (
    R_gl_cam,
    SplitData,
    decode_mask,
    depth_path,
    intrinsic_matrix,
    label_of,
    load_predictions,
    load_split,
    model_id_of,
    motion_cam,
)
from opdsynth.dataset.records import CATEGORY_NAMES
from opdsynth.inspect.charts import LABEL_COLOURS

GT_AXIS_COLOUR = (255, 220, 0)
AXIS_OK_COLOUR, AXIS_NEAR_COLOUR, AXIS_BAD_COLOUR = (0, 200, 0), (255, 140, 0), (230, 20, 20)
UNMATCHED_COLOUR = (150, 150, 150)
AXIS_OK_DEG, AXIS_NEAR_DEG = 5.0, 10.0
AXIS_LENGTH_OF_DIAGONAL = 0.3
CAPTION_PX, HEADER_PX, PAD_PX, PAIR_GAP_PX = 34, 40, 6, 3
MASK_ALPHA = 0.45


@dataclass(frozen=True)
class PreviewConfig:
    root: Path
    out: Path
    split: str = "valid"
    n: int = 16
    seed: int = 0
    predictions: Path | None = None
    min_score: float = 0.5  # predictions drawn
    tile: int = 256


@dataclass(frozen=True)
class TileBox:
    image_id: int
    kind: str  # "gt" | "pred"
    x: int  # top-left of the image area in the sheet, pixels
    y: int
    size: int


@dataclass(frozen=True)
class PreviewResult:
    path: Path
    width: int
    height: int
    rows: int
    cols: int
    tiles: tuple[TileBox, ...] = field(default=())


@dataclass(frozen=True)
class DrawnPart:
    """One part to draw on a tile, in the image's own pixel and camera frames."""

    mask: np.ndarray  # H x W bool
    label: str
    motion_type: str  # rotation | translation
    axis_cam: np.ndarray
    origin_cam: np.ndarray
    arrow_colour: tuple[int, int, int]
    tag: str


# ------------------------------------------------------------------------------------------------------
# Geometry


def project_cam(points_cam: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(N, 2) pixels of OpenGL camera-frame points (z < 0 in front): u = fx·X/(−Z) + cx, v = −fy·Y/(−Z) + cy."""
    p = np.atleast_2d(np.asarray(points_cam, float))
    depth = -p[:, 2]
    return np.stack([K[0, 0] * p[:, 0] / depth + K[0, 2], -K[1, 1] * p[:, 1] / depth + K[1, 2]], axis=1)


def clip_in_front(a_cam: np.ndarray, b_cam: np.ndarray, near_m: float = 1e-2):
    """The part of segment a-b with z <= -near (in front of the camera), or None."""
    a, b = np.asarray(a_cam, float), np.asarray(b_cam, float)
    za, zb = a[2] + near_m, b[2] + near_m  # <= 0 is in front
    if za > 0 and zb > 0:
        return None
    if za > 0:
        a = a + (b - a) * (za / (za - zb))
    elif zb > 0:
        b = b + (a - b) * (zb / (zb - za))
    return a, b


def axis_error_deg(axis_a, axis_b) -> float:
    """Sign-agnostic angle between two axis lines, degrees in [0, 90]."""
    a, b = np.asarray(axis_a, float), np.asarray(axis_b, float)
    cos = abs(float(a @ b)) / max(float(np.linalg.norm(a) * np.linalg.norm(b)), 1e-12)
    return math.degrees(math.acos(min(cos, 1.0)))


def accuracy_colour(angle_deg: float | None) -> tuple[int, int, int]:
    if angle_deg is None:
        return UNMATCHED_COLOUR
    if angle_deg <= AXIS_OK_DEG:
        return AXIS_OK_COLOUR
    return AXIS_NEAR_COLOUR if angle_deg <= AXIS_NEAR_DEG else AXIS_BAD_COLOUR


def arrow_anchor_cam(part: DrawnPart, K: np.ndarray) -> np.ndarray:
    """Where the arrow starts: the origin of a rotation; for a translation (whose origin is arbitrary) the
    point under the mask centroid at the origin's depth, so the arrow sits on the part."""
    origin = np.asarray(part.origin_cam, float)
    if part.motion_type == "rotation" or not part.mask.any() or origin[2] >= 0:
        return origin
    rows, cols = np.nonzero(part.mask)
    u, v, d = cols.mean() + 0.5, rows.mean() + 0.5, -origin[2]
    return np.array([(u - K[0, 2]) * d / K[0, 0], -(v - K[1, 2]) * d / K[1, 1], -d])


def axis_segment_px(anchor_cam, axis_cam, length_m: float, K: np.ndarray, scale: float = 1.0):
    """Pixels (scaled) of anchor and anchor + length·axis, clipped to the space in front of the camera."""
    a = np.asarray(anchor_cam, float)
    seg = clip_in_front(a, a + length_m * np.asarray(axis_cam, float))
    if seg is None:
        return None
    uv = project_cam(np.stack(seg), K) * scale
    return uv[0], uv[1]


# ------------------------------------------------------------------------------------------------------
# Choosing images


def _state_key(image: dict) -> tuple[str, int]:
    extra = image.get("opdsynth")
    if extra is not None:
        return str(extra.get("part_id") or ""), int(extra.get("state_index", 0))
    fields = image["file_name"].rsplit(".", 1)[0].split("+")[0].split("-")  # <model>-<p>-<state>-<view>
    return (fields[1], int(fields[2])) if len(fields) >= 4 else ("", 0)


def _K(image: dict) -> np.ndarray:
    return intrinsic_matrix(image, int(image["height"]), int(image["width"]))


def select_images(data: SplitData, n: int, seed: int) -> list[dict]:
    """n images with annotations, seeded: objects round-robin, each object cycling through its motion
    states (a random view and background variant of each) before it repeats a state."""
    rng = np.random.default_rng(seed)
    by_object: dict[int, dict[tuple, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for im in data.images:
        if data.annotations(im["id"]):
            by_object[model_id_of(im)][_state_key(im)].append(im)
    objects = sorted(by_object)
    objects = [objects[i] for i in rng.permutation(len(objects))]
    queues = {}
    for m in objects:
        keys = sorted(by_object[m])
        lists = [
            [by_object[m][keys[k]][i] for i in rng.permutation(len(by_object[m][keys[k]]))]
            for k in rng.permutation(len(keys))
        ]
        queues[m] = [lst[i] for i in range(max(map(len, lists))) for lst in lists if i < len(lst)]
    chosen: list[dict] = []
    while len(chosen) < n and any(queues.values()):
        for m in objects:
            if queues[m] and len(chosen) < n:
                chosen.append(queues[m].pop(0))
    return chosen


# ------------------------------------------------------------------------------------------------------
# Parts of an image: ground truth and predictions


def gt_parts(data: SplitData, image: dict) -> list[DrawnPart]:
    out = []
    for a in data.annotations(image["id"]):
        m, label = a["motion"], label_of(a)
        axis_cam, origin_cam = motion_cam(m)
        out.append(
            DrawnPart(
                decode_mask(a["segmentation"], image["height"], image["width"]),
                label,
                m["type"],
                R_gl_cam(image) @ np.asarray(axis_cam, float),
                R_gl_cam(image) @ np.asarray(origin_cam, float),
                GT_AXIS_COLOUR,
                f"{label} · {m['type']}",
            )
        )
    return out


def predictions_by_image(path: Path) -> dict[int, list[dict]]:
    """The records of a prediction file (reader.load_predictions), grouped by image_id."""
    out: dict[int, list[dict]] = defaultdict(list)
    for r in load_predictions(path):
        out[r["image_id"]].append(r)
    return dict(out)


def _in_gl(image: dict, records: list[dict]) -> list[dict]:
    """Prediction records with their motion in the OpenGL camera frame the drawing uses (see R_gl_cam)."""
    R = R_gl_cam(image)
    return [
        {**r, "motion": {**r["motion"], "axis": R @ np.asarray(r["motion"]["axis"], float),
                         "origin": R @ np.asarray(r["motion"]["origin"], float)}}
        for r in records
    ]  # fmt: skip


def _iou(a: np.ndarray, b: np.ndarray) -> float:
    union = np.logical_or(a, b).sum()
    return float(np.logical_and(a, b).sum() / union) if union else 0.0


def predicted_parts(
    gt: list[DrawnPart], records: list[dict], height: int, width: int, min_score: float
) -> list[DrawnPart]:
    """Predictions scoring >= min_score, each matched to the truth of best mask IoU and coloured by its
    axis error against it (grey when it overlaps no truth)."""
    out = []
    for r in sorted(records, key=lambda r: -r["score"]):
        if r["score"] < min_score:
            continue
        mask = decode_mask(r["segmentation"], height, width)
        if mask.shape != (height, width):
            raise ValueError(f"prediction for image {r['image_id']}: mask {mask.shape}, image {(height, width)}")
        ious = [_iou(mask, g.mask) for g in gt]
        best = int(np.argmax(ious)) if ious and max(ious) > 0 else None
        m = r["motion"]
        angle = None if best is None else axis_error_deg(m["axis"], gt[best].axis_cam)
        label = CATEGORY_NAMES.get(int(r["category_id"]), "door")
        tag = f"{label} · {m['type'][:5]}. {r['score']:.2f}" + ("" if angle is None else f" · {angle:.0f}°")
        out.append(
            DrawnPart(
                mask,
                label,
                m["type"],
                np.asarray(m["axis"], float),
                np.asarray(m["origin"], float),
                accuracy_colour(angle),
                tag,
            )
        )
    return out


# ------------------------------------------------------------------------------------------------------
# Drawing


def _font(size: int) -> ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def draw_tile(rgb: np.ndarray, parts: list[DrawnPart], K: np.ndarray, diagonal_m: float, tile: int) -> Image.Image:
    """A tile x tile picture: masks tinted and outlined by label, then tags, then arrows."""
    h, w = rgb.shape[:2]
    scale = tile / max(h, w)
    canvas = (
        cv2.resize(rgb, (round(w * scale), round(h * scale)), interpolation=cv2.INTER_AREA)
        if scale != 1
        else rgb.copy()
    )
    canvas = canvas.astype(np.float32)
    masks = [
        cv2.resize(p.mask.astype(np.uint8), canvas.shape[1::-1], interpolation=cv2.INTER_NEAREST) > 0
        for p in parts
    ]
    for p, m in zip(parts, masks, strict=True):
        canvas[m] = (1 - MASK_ALPHA) * canvas[m] + MASK_ALPHA * np.array(LABEL_COLOURS[p.label], np.float32)
    canvas = np.ascontiguousarray(canvas.round().clip(0, 255).astype(np.uint8))
    for p, m in zip(parts, masks, strict=True):
        contours, _ = cv2.findContours(m.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
        cv2.drawContours(canvas, contours, -1, LABEL_COLOURS[p.label], 1, cv2.LINE_AA)
    image = Image.fromarray(canvas)
    if image.size != (tile, tile):
        framed = Image.new("RGB", (tile, tile), (255, 255, 255))
        framed.paste(image, (0, 0))
        image = framed
    draw, font = ImageDraw.Draw(image), _font(12)
    placed: list[tuple[int, int, int, int]] = []
    for p, m in zip(parts, masks, strict=True):
        rows, cols = np.nonzero(m)
        if len(rows) == 0:
            continue
        l, t, r, b = draw.textbbox((0, 0), p.tag, font=font)
        tw, th = r - l + 4, b - t + 4
        x = min(max(int(cols.min()), 0), tile - tw)
        y = min(max(int(rows.min()) - th - 1, 0), tile - th)
        for _ in range(tile // th):  # tags of overlapping parts stack downwards instead of covering each other
            if not any(x < px + pw and px < x + tw and y < py + ph and py < y + th for px, py, pw, ph in placed):
                break
            y = y + th + 1 if y + 2 * th + 1 <= tile else 0
        placed.append((x, y, tw, th))
        draw.rectangle([x, y, x + tw - 1, y + th - 1], fill=LABEL_COLOURS[p.label])
        draw.text((x + 2 - l, y + 2 - t), p.tag, fill=(255, 255, 255), font=font)
    canvas = np.array(image)  # arrows last: the geometry stays visible over the tags
    length_m = AXIS_LENGTH_OF_DIAGONAL * diagonal_m
    for p in parts:
        seg = axis_segment_px(arrow_anchor_cam(p, K), p.axis_cam, length_m, K, scale)
        if seg is not None:
            _draw_arrow(canvas, seg[0], seg[1], p.arrow_colour, p.motion_type == "rotation")
    return Image.fromarray(canvas)


def _draw_arrow(canvas: np.ndarray, a_px, b_px, colour, dot: bool) -> None:
    size = canvas.shape[0]
    lo, hi = -4 * size, 5 * size  # keep cv2's integer maths sane for far-away points
    a = tuple(int(round(min(max(v, lo), hi))) for v in a_px)
    b = tuple(int(round(min(max(v, lo), hi))) for v in b_px)
    ok, a, b = cv2.clipLine((0, 0, canvas.shape[1], canvas.shape[0]), a, b)
    if not ok:
        return
    length = math.hypot(b[0] - a[0], b[1] - a[1])
    tip = min(0.5, 10.0 / max(length, 1.0))
    cv2.arrowedLine(canvas, a, b, (0, 0, 0), 5, cv2.LINE_AA, tipLength=tip)
    cv2.arrowedLine(canvas, a, b, colour, 3, cv2.LINE_AA, tipLength=tip)
    if dot and (round(a_px[0]), round(a_px[1])) == a:
        cv2.circle(canvas, a, 5, (0, 0, 0), -1, cv2.LINE_AA)
        cv2.circle(canvas, a, 4, colour, -1, cv2.LINE_AA)


def _caption(image: dict, data: SplitData, kind: str, parts: list[DrawnPart], min_score: float) -> tuple[str, str]:
    if kind == "pred":
        errors = [p.tag.rsplit(" · ", 1)[1] for p in parts if p.tag.endswith("°")]
        return (
            f"prediction: {len(parts)} part(s) scoring >= {min_score:.2f}",
            "axis errors: " + (", ".join(errors) if errors else "none matched"),
        )
    stem = image["file_name"].rsplit(".", 1)[0]
    part, state = _state_key(image)
    if state == 0:
        what = "all closed"
    else:
        openness = [
            a["motion"].get("openness") for a in data.annotations(image["id"]) if a["motion"].get("partId") == part
        ]
        amount = f" {100 * openness[0]:.0f}% open" if openness and openness[0] is not None else f" state {state}"
        what = f"part {part}{amount}"
    return stem, f"{image.get('label', '')} · {what}"


def grid_shape(n: int, pairs: bool) -> tuple[int, int]:
    """(rows, cols) of n cells; a pair cell is two tiles wide, so fewer columns."""
    if n <= 0:
        return 0, 0
    cols = max(1, math.ceil(math.sqrt(n / 2 if pairs else n)))
    return math.ceil(n / cols), cols


def _header(sheet: Image.Image, title: str, pairs: bool) -> None:
    draw, font = ImageDraw.Draw(sheet), _font(14)
    draw.text((PAD_PX, 4), title, fill=(0, 0, 0), font=font)
    items = [(LABEL_COLOURS[k], k) for k in ("drawer", "door", "lid")]
    items += [(GT_AXIS_COLOUR, "true axis")]
    if pairs:
        items += [
            (AXIS_OK_COLOUR, f"predicted axis within {AXIS_OK_DEG:.0f}°"),
            (AXIS_NEAR_COLOUR, f"within {AXIS_NEAR_DEG:.0f}°"),
            (AXIS_BAD_COLOUR, f"over {AXIS_NEAR_DEG:.0f}°"),
            (UNMATCHED_COLOUR, "overlaps no true part"),
        ]
    x, small = PAD_PX, _font(12)
    for colour, text in items:
        draw.rectangle([x, 23, x + 12, 35], fill=colour, outline=(0, 0, 0))
        draw.text((x + 16, 22), text, fill=(0, 0, 0), font=small)
        x += 16 + int(draw.textlength(text, font=small)) + 12


def make_preview(cfg: PreviewConfig) -> tuple[Image.Image, PreviewResult]:
    """The contact sheet and its layout (not written)."""
    if cfg.n < 1:
        raise ValueError(f"--n {cfg.n}: must be >= 1")
    if cfg.tile < 64:
        raise ValueError(f"tile {cfg.tile}: must be >= 64 pixels")
    data = load_split(cfg.root, cfg.split)
    preds = predictions_by_image(cfg.predictions) if cfg.predictions else None
    chosen = select_images(data, cfg.n, cfg.seed)
    if not chosen:
        raise ValueError(f"{cfg.root}: split {cfg.split!r} has no image with an annotation")
    pairs = preds is not None
    rows, cols = grid_shape(len(chosen), pairs)
    cell_w = 2 * cfg.tile + PAIR_GAP_PX if pairs else cfg.tile
    cell_h = cfg.tile + CAPTION_PX
    width, height = PAD_PX + cols * (cell_w + PAD_PX), HEADER_PX + rows * (cell_h + PAD_PX)
    sheet = Image.new("RGB", (width, max(height, HEADER_PX + PAD_PX)), (235, 235, 235))
    title = f"{Path(cfg.root).name} / {cfg.split}: {len(chosen)} of {len(data.images)} images (seed {cfg.seed})"
    _header(sheet, title, pairs)
    draw, font = ImageDraw.Draw(sheet), _font(11)
    boxes = []
    for i, image in enumerate(chosen):
        r, c = divmod(i, cols)
        x0, y0 = PAD_PX + c * (cell_w + PAD_PX), HEADER_PX + r * (cell_h + PAD_PX)
        rgb = cv2.cvtColor(cv2.imread(str(data.image_path(image)), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        K, diag = _K(image), float(image.get("diagonal", 1.0))
        gt = gt_parts(data, image)
        panels = [("gt", gt)]
        if pairs:
            panels.append(
                (
                    "pred",
                    predicted_parts(
                        gt,
                        _in_gl(image, preds.get(image["id"], [])),
                        image["height"],
                        image["width"],
                        cfg.min_score,
                    ),
                )
            )
        for k, (kind, parts) in enumerate(panels):
            x = x0 + k * (cfg.tile + PAIR_GAP_PX)
            sheet.paste(draw_tile(rgb, parts, K, diag, cfg.tile), (x, y0))
            boxes.append(TileBox(int(image["id"]), kind, x, y0, cfg.tile))
            lines = _caption(image, data, kind, parts, cfg.min_score)
            for j, line in enumerate(lines):
                draw.text(
                    (x + 2, y0 + cfg.tile + 3 + 15 * j),
                    _fit(draw, line, font, cfg.tile - 4),
                    fill=(0, 0, 0),
                    font=font,
                )
    return sheet, PreviewResult(Path(cfg.out), sheet.width, sheet.height, rows, cols, tuple(boxes))


def _fit(draw: ImageDraw.ImageDraw, text: str, font, width: int) -> str:
    if draw.textlength(text, font=font) <= width:
        return text
    while len(text) > 4 and draw.textlength(text + "…", font=font) > width:
        text = text[:-1]
    return text + "…"


def write_preview(cfg: PreviewConfig) -> PreviewResult:
    sheet, result = make_preview(cfg)
    _save_sheet(sheet, cfg.out)
    return result


def _save_sheet(sheet: Image.Image, out: Path) -> None:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    sheet.save(out)


# ------------------------------------------------------------------------------------------------------
# Datasets side by side: the same images rendered under other settings (e.g. --randomize none and full)


@dataclass(frozen=True)
class CompareConfig:
    roots: tuple[Path, ...]  # the first chooses the images; the others must hold the same file names
    out: Path
    split: str = "valid"
    n: int = 4
    seed: int = 0
    tile: int = 192
    depth: bool = True  # a depth tile beside each colour tile


def depth_tile(depth_mm: np.ndarray, tile: int, near_m: float, far_m: float) -> Image.Image:
    """Depth in a fixed colour scale from near (yellow) to far (blue); unknown pixels and holes black."""
    d = depth_mm.astype(np.float32) / 1000.0
    t = np.clip((d - near_m) / max(far_m - near_m, 1e-6), 0.0, 1.0)
    rgb = cv2.cvtColor(
        cv2.applyColorMap((255 * (1 - t)).astype(np.uint8), cv2.COLORMAP_VIRIDIS), cv2.COLOR_BGR2RGB
    )
    rgb[d <= 0] = 0
    return Image.fromarray(cv2.resize(rgb, (tile, tile), interpolation=cv2.INTER_NEAREST))


def make_compare(cfg: CompareConfig) -> tuple[Image.Image, PreviewResult]:
    """Rows: images chosen from the first dataset; columns: each dataset's colour as written (no masks: this
    sheet is for looks) and, with `depth`, its depth in one colour scale per row, holes black."""
    if len(cfg.roots) < 2:
        raise ValueError("--compare: give at least one dataset to compare with")
    data = [load_split(r, cfg.split) for r in cfg.roots]
    chosen = select_images(data[0], cfg.n, cfg.seed)
    if not chosen:
        raise ValueError(f"{cfg.roots[0]}: split {cfg.split!r} has no image with an annotation")
    by_name = [{im["file_name"]: im for im in d.images} for d in data]
    for root, names in zip(cfg.roots[1:], by_name[1:], strict=True):
        missing = [im["file_name"] for im in chosen if im["file_name"] not in names]
        if missing:
            raise ValueError(f"{root}: split {cfg.split!r} lacks {missing[:3]} (render it with the same seed)")
    per_root = 2 if cfg.depth else 1
    cols = len(cfg.roots) * per_root
    cell_h = cfg.tile + CAPTION_PX
    width = PAD_PX + cols * (cfg.tile + PAIR_GAP_PX)
    height = HEADER_PX + len(chosen) * (cell_h + PAD_PX)
    sheet = Image.new("RGB", (width, height), (235, 235, 235))
    draw, font = ImageDraw.Draw(sheet), _font(11)
    draw.text((PAD_PX, 4), f"{cfg.split}: {len(chosen)} images side by side (seed {cfg.seed})", fill=(0, 0, 0))
    for k, root in enumerate(cfg.roots):
        x = PAD_PX + k * per_root * (cfg.tile + PAIR_GAP_PX)
        draw.text((x, 22), _fit(draw, Path(root).name, font, per_root * cfg.tile), fill=(0, 0, 0), font=font)
    boxes = []
    for i, first in enumerate(chosen):
        y0 = HEADER_PX + i * (cell_h + PAD_PX)
        images = [names[first["file_name"]] for names in by_name]
        depths = [_read_depth(d.root, im) for d, im in zip(data, images, strict=True)] if cfg.depth else []
        known = np.concatenate([z[z > 0] for z in depths]) / 1000.0 if depths else np.zeros(0)
        near, far = (float(known.min()), float(known.max())) if known.size else (0.0, 1.0)
        for k, (d, image) in enumerate(zip(data, images, strict=True)):
            x = PAD_PX + k * per_root * (cfg.tile + PAIR_GAP_PX)
            rgb = cv2.cvtColor(cv2.imread(str(d.image_path(image)), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
            tile = draw_tile(rgb, [], _K(image), 1.0, cfg.tile)  # the looks: the labels are the same
            sheet.paste(tile, (x, y0))
            boxes.append(TileBox(int(image["id"]), f"rgb:{k}", x, y0, cfg.tile))
            caption = image["file_name"] if k == 0 else _looks_caption(image)
            draw.text(
                (x + 2, y0 + cfg.tile + 3), _fit(draw, caption, font, cfg.tile - 4), fill=(0, 0, 0), font=font
            )
            if cfg.depth:
                xd = x + cfg.tile + PAIR_GAP_PX
                sheet.paste(depth_tile(depths[k], cfg.tile, near, far), (xd, y0))
                boxes.append(TileBox(int(image["id"]), f"depth:{k}", xd, y0, cfg.tile))
                holes = int(((depths[k] == 0) & (depths[0] > 0)).sum())
                text = f"depth {near:.2f}-{far:.2f} m" + (f", {holes} new holes" if k else "")
                draw.text(
                    (xd + 2, y0 + cfg.tile + 3), _fit(draw, text, font, cfg.tile - 4), fill=(0, 0, 0), font=font
                )
    return sheet, PreviewResult(Path(cfg.out), sheet.width, sheet.height, len(chosen), cols, tuple(boxes))


def _read_depth(root: Path, image: dict) -> np.ndarray:
    path = depth_path(root, image["depth_file_name"])
    depth = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if depth is None:
        raise ValueError(f"{path}: missing or not an image")
    return depth


def _looks_caption(image: dict) -> str:
    rz = (image.get("opdsynth") or {}).get("randomization")
    if not rz:
        return "not randomised"
    light = rz.get("light")
    recolored = sum(m["base_color"] is not None for m in rz.get("materials", []))
    text = rz["preset"]
    if light:
        text += f" · {light['kelvin'][1]:.0f} K"
    if "materials" in rz:
        text += f" · {recolored} recoloured"
    return text


def write_compare(cfg: CompareConfig) -> PreviewResult:
    sheet, result = make_compare(cfg)
    _save_sheet(sheet, cfg.out)
    return result
