"""Anti-aliased rendering of planar polygons into one camera or a stereo rig (tests, simulation).

Conventions
-----------
* Polygons are ``(N, 3)`` arrays of 3D vertices (metres) in the **rig frame**; a
  :class:`PlanarObject` holds polygons in its own frame (plane ``z = 0``) and is placed with
  ``X_rig = R X_obj + t``.
* Pixel ``(0, 0)`` is the centre of the top-left pixel (OpenCV); pixel ``(i, j)`` covers the
  square ``[i − ½, i + ½] × [j − ½, j + ½]``.
* Anti-aliasing is **exact area coverage** (default): each pixel gets the fraction of its
  square covered by the projected polygon, computed by the signed-area accumulation of the
  polygon edges followed by a prefix sum along rows (the method of font rasterisers). The
  alternative ``method="supersample"`` fills at ``supersample``× with ``cv2.fillPoly``/
  ``LINE_8`` and downsamples with ``INTER_AREA`` (``LINE_AA`` grows shapes by ~0.6 px and is
  never used).
* Polygons are painted in order (painter's algorithm), each with its own grey level.
* Then an optional Gaussian blur (``blur_sigma`` px, optics; computed over the painted
  pixels grown by the kernel, the rest being uniform background) and additive Gaussian sensor
  noise (``noise_sigma`` grey levels, from a seedable ``numpy.random.Generator``); output
  ``uint8`` (rounded, clipped to 0–255) or ``float32`` (unclipped).
* Ground truth: the projected polygon edges as oriented image lines ``(a, b, c)``,
  ``a² + b² = 1``, oriented from vertex ``i`` to vertex ``i + 1`` (``l ∝ p_i × p_{i+1}``), and
  as pixel segments, known exactly.

Polygons partly behind a camera are clipped against the plane ``z_cam = near`` (default
1 mm) with ``behind="clip"``, or rejected with a GeometryError (``behind="raise"``); edges
created by that clipping are flagged ``clipped`` in the ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from stereovs.errors import GeometryError
from stereovs.geometry import plucker, se3
from stereovs.geometry.camera import Camera
from stereovs.geometry.stereo import StereoRig

__all__ = [
    "PlanarObject",
    "RenderedView",
    "coverage",
    "render",
    "render_stereo",
    "triangle",
    "rectangle",
    "two_bars",
    "polygon",
    "thesis_scene",
]


# --------------------------------------------------------------------------------------------
# objects
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PlanarObject:
    """Polygons (each ``(N, 3)``, metres) in one frame, with a grey level per polygon.

    ``levels[i]`` is the grey level of polygon ``i`` (``None``: the renderer's ``foreground``).
    ``name`` is informative.
    """

    polygons: tuple
    levels: tuple = ()
    name: str = "object"

    def __post_init__(self):
        polys = []
        for i, p in enumerate(self.polygons):
            a = np.asarray(p, dtype=float)
            if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 3 or not np.all(np.isfinite(a)):
                raise GeometryError(f"PlanarObject {self.name}: polygon {i} must be (N ≥ 3, 3) finite, got {a.shape}")
            a.setflags(write=False)
            polys.append(a)
        object.__setattr__(self, "polygons", tuple(polys))
        levels = tuple(self.levels) if self.levels else (None,) * len(polys)
        if len(levels) != len(polys):
            raise GeometryError(f"PlanarObject {self.name}: {len(levels)} levels for {len(polys)} polygons")
        object.__setattr__(self, "levels", levels)

    def transformed(self, R=None, t=None, T=None) -> "PlanarObject":
        """The object moved by ``X' = R X + t`` (or a 4×4 ``T``)."""
        if T is not None:
            R, t = se3.split(T)
        R = np.eye(3) if R is None else np.asarray(R, float)
        t = np.zeros(3) if t is None else np.asarray(t, float)
        return PlanarObject(tuple(p @ R.T + t for p in self.polygons), self.levels, self.name)

    @property
    def edges(self) -> np.ndarray:
        """All polygon edges as 3D segments ``(E, 2, 3)``, polygon after polygon, vertex ``i → i+1``."""
        segs = [np.stack([p, np.roll(p, -1, axis=0)], axis=1) for p in self.polygons]
        return np.concatenate(segs, axis=0)


def polygon(vertices_xy, *, name: str = "polygon", level=None) -> PlanarObject:
    """A single planar polygon from 2D vertices ``(N, 2)`` (metres) in the plane ``z = 0``."""
    v = np.asarray(vertices_xy, dtype=float)
    if v.ndim != 2 or v.shape[1] != 2:
        raise GeometryError(f"polygon: vertices must be (N, 2), got {v.shape}")
    return PlanarObject((np.column_stack([v, np.zeros(len(v))]),), (level,), name)


def triangle(radius: float = 0.1, rotation_deg: float = 20.0, *, level=None) -> PlanarObject:
    """Equilateral triangle of circumradius ``radius`` (m) in ``z = 0``, centred on the origin.

    With ``rotation_deg = 0`` one edge is horizontal (parallel to a horizontal stereo
    baseline, hence not reconstructible); the default 20° keeps every edge ≥ 20° away from
    the horizontal (edges at 20°, 80° and 140°). The thesis object is a white triangle on a
    black background (§3.1.5).
    """
    a = np.deg2rad(np.array([90.0, 210.0, 330.0]) + rotation_deg)
    # image y points down: a vertex "up" in the image is at negative y
    return polygon(np.column_stack([radius * np.cos(a), -radius * np.sin(a)]), name="triangle", level=level)


def rectangle(width: float = 0.16, height: float = 0.1, rotation_deg: float = 30.0, *, level=None) -> PlanarObject:
    """Rectangle ``width × height`` (m) in ``z = 0``, centred, rotated by ``rotation_deg`` in its plane."""
    x, y = width / 2.0, height / 2.0
    pts = np.array([[-x, -y], [x, -y], [x, y], [-x, y]])
    c, s = np.cos(np.deg2rad(rotation_deg)), np.sin(np.deg2rad(rotation_deg))
    return polygon(pts @ np.array([[c, s], [-s, c]]), name="rectangle", level=level)


def two_bars(
    length: float = 0.16, width: float = 0.02, angle_deg: float = 70.0, rotation_deg: float = 60.0, *, level=None
) -> PlanarObject:
    """Two bars of ``length × width`` (m) joined at one end (a hinge), ``angle_deg`` apart.

    The first bar points along ``rotation_deg`` from the +x axis (image convention, y down),
    the second along ``rotation_deg + angle_deg``; both start at the joint (origin). Each bar
    is one polygon, so their long edges are the object's lines (the thesis's two-line object
    with a virtual third line, §3.4). The second bar is painted over the first at the joint.
    """
    polys = []
    for ang in (rotation_deg, rotation_deg + angle_deg):
        u = np.array([np.cos(np.deg2rad(ang)), -np.sin(np.deg2rad(ang))])
        n = np.array([-u[1], u[0]])
        hw = width / 2.0
        start = -u * hw  # the bars overlap over a square at the joint
        pts = np.array([start - n * hw, start + u * (length + hw) - n * hw, start + u * (length + hw) + n * hw, start + n * hw])
        polys.append(np.column_stack([pts, np.zeros(4)]))
    return PlanarObject(tuple(polys), (level, level), "two_bars")


def thesis_scene(obj: PlanarObject | None = None, depth: float = 1.0, tilt_deg: float = 10.0) -> PlanarObject:
    """``obj`` (default :func:`triangle`) facing the rig at ``depth`` m, tilted by ``tilt_deg`` about x."""
    obj = triangle() if obj is None else obj
    a = np.deg2rad(tilt_deg)
    R = np.array([[1.0, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    return obj.transformed(R, np.array([0.0, 0.0, depth]))


# --------------------------------------------------------------------------------------------
# rasterisation
# --------------------------------------------------------------------------------------------
def coverage(polygon_px, width: int, height: int) -> np.ndarray:
    """Exact area coverage ``(height, width)`` in [0, 1] of a polygon given in pixels ``(N, 2)``.

    Non-zero winding for simple polygons of either orientation; self-intersecting polygons
    get ``min(|winding area|, 1)``. Vertices may lie outside the image.
    """
    x0, y0, box = coverage_box(polygon_px, width, height)
    out = np.zeros((height, width))
    out[y0 : y0 + box.shape[0], x0 : x0 + box.shape[1]] = box
    return out


def coverage_box(polygon_px, width: int, height: int) -> tuple[int, int, np.ndarray]:
    """Exact area coverage of a polygon restricted to its bounding box in the image.

    Returns ``(x0, y0, box)``: the coverage of the pixels ``[y0 : y0 + h, x0 : x0 + w]``
    (``box`` is ``(h, w)``, possibly empty); every other pixel has coverage 0. Same values as
    :func:`coverage`, at the cost of the box only.
    """
    P = np.asarray(polygon_px, dtype=float)
    if P.ndim != 2 or P.shape[1] != 2 or not np.all(np.isfinite(P)):
        raise GeometryError(f"coverage: polygon must be (N, 2) finite pixels, got shape {P.shape}")
    # cell coordinates: pixel i covers [i, i+1)
    P = P + 0.5
    lo = np.floor(P.min(axis=0))
    hi = np.ceil(P.max(axis=0))
    x0 = int(min(max(lo[0], 0.0), width))
    y0 = int(min(max(lo[1], 0.0), height))
    x1 = int(min(max(hi[0] + 1.0, 0.0), width))
    y1 = int(min(max(hi[1], 0.0), height))
    if x1 <= x0 or y1 <= y0:
        return x0, y0, np.zeros((max(y1 - y0, 0), max(x1 - x0, 0)))
    # pieces left of the image accumulate in column 0, right of it are dropped: with
    # x0 = 0 (or no piece left of x0) and x1 = width (or no piece right of x1) the box
    # computation is the full-image one
    return x0, y0, _coverage_cells(P - np.array([x0, y0], float), x1 - x0, y1 - y0)


#: Coverage below this (px²) is rounding of the running sum, not area (:func:`_coverage_cells`).
_COVERAGE_SNAP = 1e-9


def _coverage_cells(P, width: int, height: int) -> np.ndarray:
    """Coverage of a polygon in cell coordinates (cell ``(i, j)`` spans ``[i, i+1) × [j, j+1)``)."""
    acc = np.zeros((height, width + 2))
    Q = np.roll(P, -1, axis=0)
    for (x0, y0), (x1, y1) in zip(P, Q):
        if y0 == y1:
            continue
        ylo, yhi = max(min(y0, y1), 0.0), min(max(y0, y1), float(height))
        if ylo >= yhi:
            continue
        # parameters where the edge crosses integer x, integer y, and the clip rows
        ts = [np.array([0.0, 1.0]), (np.array([ylo, yhi]) - y0) / (y1 - y0)]
        iy = np.arange(np.ceil(ylo), np.floor(yhi) + 1)
        ts.append((iy - y0) / (y1 - y0))
        if x0 != x1:
            xa, xb = min(x0, x1), max(x0, x1)
            ix = np.arange(np.ceil(max(xa, 0.0)), np.floor(min(xb, float(width))) + 1)
            ts.append((ix - x0) / (x1 - x0))
        t = np.unique(np.clip(np.concatenate(ts), 0.0, 1.0))
        ta, tb = t[:-1], t[1:]
        xs0, xs1 = x0 + ta * (x1 - x0), x0 + tb * (x1 - x0)
        ys0, ys1 = y0 + ta * (y1 - y0), y0 + tb * (y1 - y0)
        ym = 0.5 * (ys0 + ys1)
        keep = (ym >= 0.0) & (ym < height) & (tb > ta)
        xs0, xs1, ys0, ys1, ym = xs0[keep], xs1[keep], ys0[keep], ys1[keep], ym[keep]
        xm = 0.5 * (xs0 + xs1)
        right = xm >= width
        xs0, xs1, ys0, ys1, ym, xm = (a[~right] for a in (xs0, xs1, ys0, ys1, ym, xm))
        left = xm < 0.0
        xm = np.where(left, 0.0, xm)
        cx = np.floor(xm).astype(np.int64)
        cy = np.floor(ym).astype(np.int64)
        dy = ys1 - ys0
        f = xm - cx  # mid-abscissa of the piece inside its cell (exact trapezoid area)
        np.add.at(acc, (cy, cx), dy * (1.0 - f))
        np.add.at(acc, (cy, cx + 1), dy * f)
    cov = np.abs(np.cumsum(acc, axis=1)[:, :width])
    # the running sum of edges that cancel leaves ~1e-14 of rounding right of the polygon
    # (inside its box): snap it to the exact 0, so that ``coverage > 0`` is the polygon
    cov[cov < _COVERAGE_SNAP] = 0.0
    return np.minimum(cov, 1.0)


def _coverage_supersampled(polygon_px, width: int, height: int, factor: int) -> np.ndarray:
    """Coverage by ``factor``× supersampling with ``fillPoly(LINE_8)`` and ``INTER_AREA``."""
    shift = 8
    hi = (np.asarray(polygon_px, float) + 0.5) * factor - 0.5
    pts = np.round(hi * (1 << shift)).astype(np.int32).reshape(-1, 1, 2)
    canvas = np.zeros((height * factor, width * factor), np.uint8)
    cv2.fillPoly(canvas, [pts], 255, lineType=cv2.LINE_8, shift=shift)
    small = cv2.resize(canvas.astype(np.float32) / 255.0, (width, height), interpolation=cv2.INTER_AREA)
    return small


def _clip_near(Xc: np.ndarray, near: float) -> tuple[np.ndarray, np.ndarray]:
    """Sutherland–Hodgman clip of a camera-frame polygon to ``z ≥ near``.

    Returns the clipped vertices and, per output edge ``i → i+1``, the index of the source
    edge (−1 for an edge created on the clipping plane).
    """
    out, src = [], []
    n = len(Xc)
    for i in range(n):
        a, b = Xc[i], Xc[(i + 1) % n]
        ina, inb = a[2] >= near, b[2] >= near
        if ina:
            out.append(a)
            src.append(i)
        if ina != inb:
            s = (near - a[2]) / (b[2] - a[2])
            out.append(a + s * (b - a))
            # a leaving intersection starts an edge on the clip plane; an entering one
            # starts the visible part of source edge i
            src.append(-1 if ina else i)
    if not out:
        return np.zeros((0, 3)), np.zeros(0, int)
    return np.array(out), np.array(src)


@dataclass(frozen=True)
class RenderedView:
    """A rendered image with its exact ground truth.

    ``image`` ``(H, W)`` uint8 or float32; ``lines`` ``(E, 3)`` oriented image lines of the
    edges (``a² + b² = 1``, pixels); ``segments`` ``(E, 2, 2)`` edge end points in pixels
    (after near-plane clipping, not clipped to the image); ``edges3d`` ``(E, 2, 3)`` the 3D
    segments in the rig frame; ``polygon_index`` ``(E,)``; ``clipped`` ``(E,)`` True for edges
    created by near-plane clipping (not real edges: their ``lines`` are still exact).
    ``coverage`` ``(H, W)`` the union coverage before blur and noise.
    """

    image: np.ndarray
    lines: np.ndarray
    segments: np.ndarray
    edges3d: np.ndarray
    polygon_index: np.ndarray
    clipped: np.ndarray
    coverage: np.ndarray = field(repr=False)

    @property
    def lengths(self) -> np.ndarray:
        """Edge lengths in pixels."""
        return np.linalg.norm(self.segments[:, 1] - self.segments[:, 0], axis=-1)


def _as_polygons(scene) -> tuple[list[np.ndarray], list]:
    if isinstance(scene, PlanarObject):
        return list(scene.polygons), list(scene.levels)
    if isinstance(scene, (list, tuple)):
        polys, levels = [], []
        for item in scene:
            if isinstance(item, PlanarObject):
                polys += list(item.polygons)
                levels += list(item.levels)
            else:
                polys.append(np.asarray(item, float))
                levels.append(None)
        return polys, levels
    a = np.asarray(scene, float)
    if a.ndim == 2:
        return [a], [None]
    raise GeometryError("render: scene must be a PlanarObject, a polygon (N, 3) or a list of them")


def render(
    camera: Camera,
    scene,
    *,
    foreground: float = 230.0,
    background: float = 30.0,
    blur_sigma: float = 0.0,
    noise_sigma: float = 0.0,
    rng: np.random.Generator | int | None = None,
    dtype=np.uint8,
    method: str = "exact",
    supersample: int = 8,
    near: float = 1e-3,
    behind: str = "clip",
) -> RenderedView:
    """Render ``scene`` (polygons in the rig frame, or a placed :class:`PlanarObject`) in ``camera``.

    Contrast is ``foreground − background`` (grey levels). ``rng`` is a Generator or a seed
    (``None``: fresh entropy). ``method`` ``"exact"`` (area coverage) or ``"supersample"``
    (``supersample`` ≥ 4). ``behind``: ``"clip"`` clips polygons to ``z_cam ≥ near`` (m),
    ``"raise"`` raises GeometryError if any vertex is closer than ``near``.
    """
    if method not in ("exact", "supersample"):
        raise GeometryError(f"render: method must be 'exact' or 'supersample', got {method!r}")
    if method == "supersample" and int(supersample) < 4:
        raise GeometryError(f"render: supersample must be ≥ 4, got {supersample}")
    if behind not in ("clip", "raise"):
        raise GeometryError(f"render: behind must be 'clip' or 'raise', got {behind!r}")
    if blur_sigma < 0 or noise_sigma < 0:
        raise GeometryError(f"render: blur_sigma and noise_sigma must be ≥ 0, got {blur_sigma}, {noise_sigma}")
    W, H = int(camera.width), int(camera.height)
    polys, levels = _as_polygons(scene)
    img = np.full((H, W), float(background))
    union = np.zeros((H, W))
    lines, segs, e3d, pidx, clipped = [], [], [], [], []
    box = (W, H, 0, 0)  # pixels painted: x0, y0, x1, y1 (the rest is background)
    for k, (P, lev) in enumerate(zip(polys, levels)):
        Xc = camera.to_camera(P)
        if np.any(Xc[:, 2] < near):
            if behind == "raise":
                raise GeometryError(
                    f"render ({camera.name}): polygon {k} has {int(np.count_nonzero(Xc[:, 2] < near))} vertex(es) "
                    f"closer than near={near} m or behind the camera"
                )
        C, src = _clip_near(Xc, near)
        if len(C) < 3:
            continue
        px = C @ camera.K.T
        px = px[:, :2] / px[:, 2:3]
        if method == "exact":
            x0, y0, cov = coverage_box(px, W, H)
        else:
            x0, y0, cov = 0, 0, _coverage_supersampled(px, W, H, int(supersample))
        level = float(foreground if lev is None else lev)
        if cov.size:
            win = (slice(y0, y0 + cov.shape[0]), slice(x0, x0 + cov.shape[1]))
            img[win] = img[win] * (1.0 - cov) + level * cov
            union[win] = np.maximum(union[win], cov)
            box = (min(box[0], x0), min(box[1], y0), max(box[2], x0 + cov.shape[1]), max(box[3], y0 + cov.shape[0]))
        # ground truth edges: rig-frame 3D segments of the clipped polygon
        Xr = (C - camera.t) @ camera.R  # back to the rig frame
        nxt = np.roll(np.arange(len(C)), -1)
        keep = np.linalg.norm(px[nxt] - px, axis=-1) >= 1e-9
        i_, j_ = np.flatnonzero(keep), nxt[keep]
        if len(i_):
            v, w = plucker.from_points(Xr[i_], Xr[j_])
            lines.extend(camera.project_lines(v, w))
            segs.extend(np.stack([px[i_], px[j_]], axis=1))
            e3d.extend(np.stack([Xr[i_], Xr[j_]], axis=1))
            pidx.extend([k] * len(i_))
            clipped.extend((src[i_] < 0).tolist())
    if blur_sigma > 0 and box[2] > box[0]:
        # the background is uniform: blurring the painted box grown by the kernel radius is
        # the whole image's blur (replicated borders are background or the image's own)
        ks = 2 * int(np.ceil(4.0 * blur_sigma)) + 1
        g = ks // 2 + 1
        win = (slice(max(box[1] - g, 0), min(box[3] + g, H)), slice(max(box[0] - g, 0), min(box[2] + g, W)))
        img[win] = cv2.GaussianBlur(img[win], (ks, ks), blur_sigma, borderType=cv2.BORDER_REPLICATE)
    if noise_sigma > 0:
        gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
        img = img + gen.normal(0.0, noise_sigma, img.shape)
    if np.dtype(dtype) == np.uint8:
        out = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    elif np.dtype(dtype) in (np.dtype(np.float32), np.dtype(np.float64)):
        out = img.astype(dtype)
    else:
        raise GeometryError(f"render: dtype must be uint8, float32 or float64, got {dtype}")
    E = len(lines)
    return RenderedView(
        image=out,
        lines=np.array(lines).reshape(E, 3),
        segments=np.array(segs).reshape(E, 2, 2),
        edges3d=np.array(e3d).reshape(E, 2, 3),
        polygon_index=np.array(pidx, int),
        clipped=np.array(clipped, bool),
        coverage=union,
    )


def render_stereo(rig: StereoRig, scene, *, rng: np.random.Generator | int | None = None, **kwargs) -> tuple[RenderedView, RenderedView]:
    """Render ``scene`` in both cameras of ``rig`` (independent noise from one generator)."""
    gen = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    return render(rig.left, scene, rng=gen, **kwargs), render(rig.right, scene, rng=gen, **kwargs)
