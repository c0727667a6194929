"""The review page of `opdsynth relabel-parts --review DIR`: pass two of the relabeling, in a browser.

For every candidate part of every object (the openable parts and the excluded moving links) SAPIEN renders a
strip of frames of the part moving from its closed to its open value, with the part's pixels highlighted.
`write_review_page` embeds them (base64 JPEG) and the records into one self-contained HTML page; in it the
reviewer accepts, rejects or relabels parts and corrects closed values, and saves an overrides file that
`relabel-parts --overrides` reads (format: `opdsynth.assets.relabel.load_overrides`).
"""

from __future__ import annotations

import base64
import hashlib
import http.server
import json
import math
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np

from opdsynth.assets.manifest import CLOSED_FLAG, Manifest, ObjectRecord
from opdsynth.render.plan import LightSpec, RenderConfig, look_at_T_world_cam

TEMPLATE = Path(__file__).with_name("review_template.html")
PAGE_NAME = "review.html"
OVERRIDES_NAME = "overrides.json"
DATA_MARK = "/*__REVIEW_DATA__*/null"
HIGHLIGHT_RGB = (255, 70, 0)
REVIEW_LIGHT = LightSpec(0.45, ((0.4, 0.6, -1.0), (-0.6, -0.2, -0.5)), (0.9, 0.35))
VIEW_AZIMUTH_DEG, VIEW_ELEVATION_DEG = 32.0, 24.0


@dataclass(frozen=True)
class ReviewConfig:
    size: int = 160  # frame pixels
    frames: int = 5  # per candidate, closed to open
    jpeg_quality: int = 85
    fov_deg: float = 50.0

    def __post_init__(self) -> None:
        if self.frames < 2:
            raise ValueError(f"ReviewConfig.frames = {self.frames}: must be >= 2 (closed and open)")
        if not 32 <= self.size <= 1024:
            raise ValueError(f"ReviewConfig.size = {self.size}: must be in [32, 1024]")


@dataclass(frozen=True)
class Candidate:
    """One moving link to review, with its frames (data URIs) at `values` of its joint."""

    link: str
    joint: str
    kind: str  # "part" (openable, in the manifest) | "excluded"
    part_id: int | None
    raw_labels: tuple[str, ...]
    label: str | None  # the proposed label; None for an excluded link
    default_label: str  # what accepting an excluded link makes it (by its motion)
    joint_type: str
    lower: float
    upper: float
    closed_value: float
    open_value: float
    reason: str  # why it is or is not openable
    decisions: tuple[str, ...]
    values: tuple[float, ...]
    frames: tuple[str, ...]


# ------------------------------------------------------------------------------------------------------
# Frames


def object_folder(manifest: Manifest, rec: ObjectRecord) -> Path:
    return Path(manifest.data_root) / rec.path  # an absolute rec.path wins


def review_camera(lo_obj: np.ndarray, hi_obj: np.ndarray, fov_deg: float) -> np.ndarray:
    """A front-left, slightly raised view whose frustum holds the bounding sphere of the box."""
    center = (np.asarray(lo_obj) + np.asarray(hi_obj)) / 2.0
    radius = max(0.5 * float(np.linalg.norm(np.asarray(hi_obj) - np.asarray(lo_obj))), 1e-3)
    distance = 0.85 * radius / math.sin(math.radians(fov_deg) / 2.0)
    a, e = math.radians(VIEW_AZIMUTH_DEG), math.radians(VIEW_ELEVATION_DEG)
    direction = np.array([-math.cos(e) * math.cos(a), -math.cos(e) * math.sin(a), math.sin(e)])
    return look_at_T_world_cam(center + distance * direction, center)


def highlight(rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """The part tinted and outlined, the rest untouched."""
    out = rgb.astype(np.float32)
    out[mask] = 0.55 * out[mask] + 0.45 * np.array(HIGHLIGHT_RGB, np.float32)
    out = np.ascontiguousarray(out.round().astype(np.uint8))
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    cv2.drawContours(out, contours, -1, HIGHLIGHT_RGB, 1)
    return out


def jpeg_data_uri(rgb: np.ndarray, quality: int) -> str:
    ok, buf = cv2.imencode(".jpg", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("cv2 could not encode a JPEG")
    return "data:image/jpeg;base64," + base64.b64encode(buf.tobytes()).decode("ascii")


def review_candidates(renderer, manifest: Manifest, rec: ObjectRecord, cfg: ReviewConfig) -> list[Candidate]:
    """Render the frames of every candidate of one object with a loaded-on-demand `renderer`."""
    from opdsynth.assets.partnet import load_object

    folder = object_folder(manifest, rec)
    asset = load_object(folder)
    joints = {j.name: j for j in asset.joints}
    base = rec.rest_qpos() | rec.closed_qpos()
    specs = []  # (candidate fields without frames, links)
    for p in rec.parts:
        specs.append(
            (
                dict(
                    link=p.link,
                    joint=p.joint,
                    kind="part",
                    part_id=p.part_id,
                    raw_labels=p.raw_labels,
                    label=p.label,
                    default_label=p.label,
                    joint_type=p.joint_type,
                    lower=p.lower,
                    upper=p.upper,
                    closed_value=p.closed_value,
                    open_value=p.open_value,
                    reason=p.decisions[0] if p.decisions else "",
                    decisions=p.decisions,
                ),
                p.links,
            )
        )
    for e in rec.excluded:
        j = joints.get(e.joint)
        if j is None:
            raise ValueError(
                f"model {rec.model_id}: excluded link {e.link} names joint {e.joint!r}, which "
                f"{folder / 'mobility.urdf'} does not have; joints: {sorted(joints)}"
            )
        link = asset.link(e.link)
        # a continuous joint has no range: the frames show one turn, and the page gets no infinite limits
        lo_q, hi_q = (0.0, 2 * math.pi) if j.is_continuous else (j.lower, j.upper)
        specs.append(
            (
                dict(
                    link=e.link,
                    joint=e.joint,
                    kind="excluded",
                    part_id=link.part_id,
                    raw_labels=e.raw_labels,
                    label=None,
                    default_label="drawer" if j.type == "prismatic" else "door",
                    joint_type=j.type,
                    lower=lo_q,
                    upper=hi_q,
                    closed_value=lo_q,
                    open_value=hi_q,
                    reason=e.reason,
                    decisions=(),
                ),
                asset.subtree(e.link),
            )
        )
    if not specs:
        return []
    states = [{**base, s["joint"]: s["closed_value"]} for s, _ in specs]
    states += [{**base, s["joint"]: s["open_value"]} for s, _ in specs]
    boxes = [asset.bbox_obj(q) for q in states]
    lo, hi = np.min([b[0] for b in boxes], axis=0), np.max([b[1] for b in boxes], axis=0)
    T_world_cam = review_camera(lo, hi, cfg.fov_deg)
    renderer.load(folder / "mobility.urdf", REVIEW_LIGHT)
    active = set(renderer.qlimits())
    out = []
    for spec, links in specs:
        values = np.linspace(spec["closed_value"], spec["open_value"], cfg.frames)
        ids = np.array([i + 1 for i, name in enumerate(renderer.link_names) if name in set(links)], np.int32)
        frames = []
        for v in values:
            renderer.set_qpos({k: float(q) for k, q in {**base, spec["joint"]: float(v)}.items() if k in active})
            frame = renderer.render(T_world_cam)
            frames.append(jpeg_data_uri(highlight(frame.rgb, np.isin(frame.link_ids, ids)), cfg.jpeg_quality))
        out.append(Candidate(**spec, values=tuple(float(v) for v in values), frames=tuple(frames)))
    renderer.unload()
    return out


# ------------------------------------------------------------------------------------------------------
# The page


def _review_order(rec: ObjectRecord) -> tuple[int, int]:
    """Objects whose closed state needs a look first, then any other flag, then the rest (stable by id)."""
    closed = any(CLOSED_FLAG in f for f in rec.flags)
    return (0 if closed else 1 if rec.flags else 2, rec.model_id)


def review_data(
    manifest: Manifest, objects: list[tuple[ObjectRecord, list[Candidate], str | None]], cfg: ReviewConfig
) -> dict:
    rows = []
    for rec, cands, error in sorted(objects, key=lambda o: _review_order(o[0])):
        rows.append(
            {
                "model_id": rec.model_id,
                "category": rec.category,
                "split": rec.split,
                "path": rec.path,
                "flags": sorted(rec.flags, key=lambda f: CLOSED_FLAG not in f),
                "error": error,
                "candidates": [asdict(c) for c in cands],
            }
        )
    digest = hashlib.sha1(
        json.dumps([(r["model_id"], [c["link"] for c in r["candidates"]]) for r in rows]).encode()
    ).hexdigest()[:12]
    return {
        "page_id": f"{digest}",
        "data_root": manifest.data_root,
        "overrides_file": manifest.overrides_file,
        "frames": cfg.frames,
        "size": cfg.size,
        "objects": rows,
    }


def render_page(data: dict) -> str:
    """The template with the data inlined; '</' is escaped so no string can close the script."""
    template = TEMPLATE.read_text()
    if DATA_MARK not in template:
        raise RuntimeError(f"{TEMPLATE} lacks the data mark {DATA_MARK!r}")
    blob = json.dumps(data, separators=(",", ":")).replace("</", "<\\/")
    return template.replace(DATA_MARK, blob)


def write_review_page(
    manifest: Manifest,
    review_dir: Path,
    cfg: ReviewConfig | None = None,
    on_object: Callable[[int, str | None], None] | None = None,
    renderer=None,
) -> Path:
    """Render every object's candidates (one renderer for all) and write `<review_dir>/review.html`.

    An object that fails to load or render is shown on the page with its error; the others go on.
    """
    cfg = cfg or ReviewConfig()
    own = renderer is None
    if own:
        from opdsynth.render.sapien_renderer import SapienRenderer

        renderer = SapienRenderer(RenderConfig(size=cfg.size, fov_deg=cfg.fov_deg))
    objects = []
    try:
        for rec in manifest.objects:
            try:
                cands, error = review_candidates(renderer, manifest, rec, cfg), None
            except (OSError, ValueError, RuntimeError, KeyError) as e:
                cands, error = [], f"{type(e).__name__}: {e}"
            objects.append((rec, cands, error))
            if on_object:
                on_object(rec.model_id, error)
    finally:
        if own:
            renderer.close()
    review_dir = Path(review_dir)
    review_dir.mkdir(parents=True, exist_ok=True)
    page = review_dir / PAGE_NAME
    tmp = page.with_name(f".{page.name}.tmp")
    tmp.write_text(render_page(review_data(manifest, objects, cfg)))
    tmp.replace(page)
    return page


# ------------------------------------------------------------------------------------------------------
# Serving (optional): the page over http://127.0.0.1, and "save" also writes overrides.json beside it


def make_review_server(review_dir: Path, port: int = 8765) -> http.server.ThreadingHTTPServer:
    review_dir = Path(review_dir).resolve()
    if not (review_dir / PAGE_NAME).is_file():
        raise ValueError(f"{review_dir} has no {PAGE_NAME}; write it with `opdsynth relabel-parts --review DIR`")

    class Handler(http.server.SimpleHTTPRequestHandler):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, directory=str(review_dir), **kwargs)

        def do_PUT(self):  # noqa: N802 (http.server's naming)
            if self.path.split("?")[0] != "/" + OVERRIDES_NAME:
                self.send_error(404, f"only /{OVERRIDES_NAME} can be written")
                return
            body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
            try:
                decisions = json.loads(body)["decisions"]
                assert isinstance(decisions, list)
            except (ValueError, KeyError, TypeError, AssertionError):
                self.send_error(400, 'expected {"decisions": [...]}')
                return
            tmp = review_dir / f".{OVERRIDES_NAME}.tmp"
            tmp.write_bytes(body)
            tmp.replace(review_dir / OVERRIDES_NAME)
            self.send_response(204)
            self.end_headers()

        def log_message(self, format, *args):  # quiet: the CLI prints the URL
            pass

    return http.server.ThreadingHTTPServer(("127.0.0.1", port), Handler)


def serve_review(
    review_dir: Path,
    port: int = 8765,
    on_ready: Callable[[str], None] | None = None,
    stop: threading.Event | None = None,
) -> None:
    """Serve until interrupted (or `stop` is set)."""
    server = make_review_server(review_dir, port)
    url = f"http://127.0.0.1:{server.server_address[1]}/{PAGE_NAME}"
    if on_ready:
        on_ready(url)
    if stop is None:
        try:
            server.serve_forever()
        finally:
            server.server_close()
        return
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    stop.wait()
    server.shutdown()
    server.server_close()
