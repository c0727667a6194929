"""Mesh primitives in the raw PartNet mesh frame, and OBJ/MTL text.

Mesh frame (as in PartNet-Mobility ``textured_objs``): y up, the object's front faces +z, x to the
right of a viewer standing in front of the object. Every primitive is a closed triangle mesh with
per-corner normals and UVs, triangles counter-clockwise seen from outside (so the geometric normal
agrees with ``vn``). UVs are in texture tiles: ``coordinate_m / tile_m``, so a texture keeps its
physical scale on panels of any size (OBJ textures repeat outside [0, 1], as in the real files).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Texture tile size: one repeat of a 64x64 texture covers this many metres of surface.
DEFAULT_TILE_M = 0.5


@dataclass(frozen=True)
class Material:
    """One OBJ material. ``texture`` names a texture registered with the object builder."""

    key: str  # deduplication key inside one object, e.g. 'body_wood'
    kd_rgb: tuple[float, float, float]
    ks: float = 0.07
    ns: float = 30.0
    texture: str | None = None


@dataclass(frozen=True)
class Prim:
    """A closed triangle mesh with one material; written as one OBJ file."""

    positions_m: np.ndarray  # (V, 3) float, mesh frame
    normals: np.ndarray  # (V, 3) unit
    uvs: np.ndarray  # (V, 2) texture tiles
    triangles: np.ndarray  # (T, 3) int, counter-clockwise seen from outside
    material: Material

    def moved(self, rot: np.ndarray, shift_m: np.ndarray) -> Prim:
        """``p -> rot @ p + shift`` (normals rotated), for opened-at-rest parts and placement."""
        return Prim(
            self.positions_m @ rot.T + shift_m,
            self.normals @ rot.T,
            self.uvs,
            self.triangles,
            self.material,
        )

    def scaled(self, centre_m: np.ndarray, scale: float) -> Prim:
        """Uniform scale about ``centre_m``; UVs are kept, so textures scale with the object."""
        return Prim((self.positions_m - centre_m) * scale, self.normals, self.uvs, self.triangles, self.material)


def _axes(k: int) -> tuple[int, int]:
    """In-plane axes (a, b) of a face with normal along axis k, with e_a x e_b = e_k."""
    return (k + 1) % 3, (k + 2) % 3


def box(lo_m, hi_m, material: Material, tile_m: float = DEFAULT_TILE_M) -> Prim:
    """Axis-aligned box from corner ``lo_m`` to ``hi_m``, 4 vertices per face (flat normals).

    The texture's u runs along the box's longest edge, so wood grain follows the panel's length.
    """
    lo = np.asarray(lo_m, dtype=float)
    hi = np.asarray(hi_m, dtype=float)
    if np.any(hi - lo <= 0):
        raise ValueError(f"degenerate box {lo.tolist()} -> {hi.tolist()}")
    grain = int(np.argmax(hi - lo))
    pos, nrm, uv, tri = [], [], [], []
    for k in range(3):
        a, b = _axes(k)
        for sign in (1.0, -1.0):
            corners_ab = [(lo[a], lo[b]), (hi[a], lo[b]), (hi[a], hi[b]), (lo[a], hi[b])]
            if sign < 0:  # reverse the order so that the face stays CCW seen from outside
                corners_ab = corners_ab[::-1]
            base = len(pos)
            for ca, cb in corners_ab:
                p = np.empty(3)
                p[k] = hi[k] if sign > 0 else lo[k]
                p[a], p[b] = ca, cb
                pos.append(p)
                n = np.zeros(3)
                n[k] = sign
                nrm.append(n)
                # u along the grain axis when it lies in the face, else along a
                if b == grain:
                    uv.append((cb / tile_m, ca / tile_m))
                else:
                    uv.append((ca / tile_m, cb / tile_m))
            tri += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return Prim(np.array(pos), np.array(nrm), np.array(uv), np.array(tri, dtype=np.int64), material)


def _ring(centre, radius, axis: int, h: float, phis: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Points on a circle at height h along ``axis``, and their outward radial directions."""
    a, b = _axes(axis)
    radial = np.zeros((len(phis), 3))
    radial[:, a] = np.cos(phis)
    radial[:, b] = np.sin(phis)
    pts = np.asarray(centre, dtype=float) + radius * radial
    pts[:, axis] += h
    return pts, radial


def cylinder(
    centre_m,
    radius_m: float,
    length_m: float,
    axis: int,
    material: Material,
    segments: int = 24,
    inner_radius_m: float = 0.0,
    tile_m: float = DEFAULT_TILE_M,
) -> Prim:
    """Cylinder along mesh axis ``axis`` (0 x, 1 y, 2 z), centred at ``centre_m``.

    With ``inner_radius_m`` > 0 it is a bin open at +axis: an inner wall with inward normals, an
    annular rim on top and a solid bottom (the inner floor is not modelled). Smooth normals on the walls, flat ones on the caps.
    """
    phis = np.linspace(0.0, 2 * np.pi, segments + 1)  # last = first, for a UV seam
    e = np.zeros(3)
    e[axis] = 1.0
    half = length_m / 2
    pos, nrm, uv, tri = [], [], [], []

    def wall(r: float, outward: bool) -> None:
        bot, radial = _ring(centre_m, r, axis, -half, phis)
        top, _ = _ring(centre_m, r, axis, half, phis)
        base = len(pos)
        for i in range(segments + 1):
            u = phis[i] * r / tile_m
            for p, v in ((bot[i], 0.0), (top[i], length_m / tile_m)):
                pos.append(p)
                nrm.append(radial[i] if outward else -radial[i])
                uv.append((u, v))
        for i in range(segments):
            b0, t0, b1, t1 = base + 2 * i, base + 2 * i + 1, base + 2 * i + 2, base + 2 * i + 3
            # (tangent, axis) is right-handed about the outward radial, so b0, b1, t1 is CCW outside
            tri.extend([(b0, b1, t1), (b0, t1, t0)] if outward else [(b0, t1, b1), (b0, t0, t1)])

    def cap(h: float, r_out: float, r_in: float, up: bool) -> None:
        outer, _ = _ring(centre_m, r_out, axis, h, phis[:-1])
        n = e if up else -e
        base = len(pos)
        a, b = _axes(axis)
        if r_in <= 0:  # a fan around the centre
            c = np.asarray(centre_m, dtype=float) + h * e
            pos.append(c)
            nrm.append(n)
            uv.append((c[a] / tile_m, c[b] / tile_m))
            for p in outer:
                pos.append(p)
                nrm.append(n)
                uv.append((p[a] / tile_m, p[b] / tile_m))
            for i in range(segments):
                j, k = base + 1 + i, base + 1 + (i + 1) % segments
                tri.append((base, j, k) if up else (base, k, j))
        else:  # an annulus between the inner and the outer wall
            inner, _ = _ring(centre_m, r_in, axis, h, phis[:-1])
            for p in np.concatenate([outer, inner]):
                pos.append(p)
                nrm.append(n)
                uv.append((p[a] / tile_m, p[b] / tile_m))
            for i in range(segments):
                o0, o1 = base + i, base + (i + 1) % segments
                i0, i1 = base + segments + i, base + segments + (i + 1) % segments
                tri.extend([(o0, o1, i1), (o0, i1, i0)] if up else [(o0, i1, o1), (o0, i0, i1)])

    wall(radius_m, True)
    if inner_radius_m > 0:
        wall(inner_radius_m, False)
        cap(half, radius_m, inner_radius_m, True)  # the rim between the walls
        # the inner floor, seen from above through the opening (just above the outer bottom)
        cap(-half + min(0.01, 0.1 * length_m), inner_radius_m, 0.0, True)
        cap(-half, radius_m, 0.0, False)
    else:
        cap(half, radius_m, 0.0, True)
        cap(-half, radius_m, 0.0, False)
    return Prim(np.array(pos), np.array(nrm), np.array(uv), np.array(tri, dtype=np.int64), material)


def _fmt_rows(prefix: str, rows: np.ndarray, decimals: int) -> list[str]:
    # round first and add 0.0 so that -0.0 prints as 0.000000: same bytes for the same geometry
    r = np.round(rows, decimals) + 0.0
    return [prefix + " " + " ".join(f"{x:.{decimals}f}" for x in row) for row in r]


def obj_text(prim: Prim, stem: str) -> str:
    """OBJ text of one primitive, referencing ``<stem>.mtl`` and its single material."""
    lines = ["# opdsynth procedural mesh", f"mtllib {stem}.mtl", f"o {stem}"]
    lines += _fmt_rows("v", prim.positions_m, 6)
    lines += _fmt_rows("vt", prim.uvs, 5)
    lines += _fmt_rows("vn", prim.normals, 5)
    lines.append("usemtl material_0")
    for a, b, c in prim.triangles + 1:  # OBJ indices are 1-based
        lines.append(f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}")
    return "\n".join(lines) + "\n"


def mtl_text(material: Material, texture_file: str | None) -> str:
    """MTL text in the layout of the real files; ``texture_file`` is relative to the MTL."""
    kd = (1.0, 1.0, 1.0) if texture_file else material.kd_rgb  # textured: Kd 1 1 1 like PartNet
    lines = [
        "newmtl material_0",
        "illum 2",
        "d 1",
        f"Ns {material.ns:.1f}",
        "Kd " + " ".join(f"{c:.4f}" for c in kd),
        "Ks " + " ".join(f"{material.ks:.4f}" for _ in range(3)),
    ]
    if texture_file:
        lines.append(f"map_Kd {texture_file}")
    return "\n".join(lines) + "\n"
