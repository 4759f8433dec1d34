"""Independent oracles for shadow beams (nothing here imports torchvec).

* ``lambert_irradiance``: Lambert's contour formula in plain numpy (form factor of a
  planar polygon, the clamped cosine / pi), for polygons entirely above the receiver.
* ``rectangle_form_factor``: closed form for an axis-aligned rectangle parallel to the
  receiver (inclusion-exclusion of the corner formula of Howell's catalogue).
* ``layered_visible_form_factor``: exact for scenes whose light is a horizontal polygon
  facing down and whose occluders all lie strictly between the receiver's height and the
  light's: occluders are projected centrally from the point onto the light's plane and
  subtracted with shapely (GEOS), then integrated with ``lambert_irradiance``.
* ``raycast_form_factor``: brute-force quadrature over the light's faces with ray casts
  against every triangle (Moller-Trumbore), for general scenes; its error is set by the
  sample spacing at shadow boundaries.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from shapely.geometry import Polygon


def lambert_irradiance(poly: np.ndarray, point: np.ndarray, normal: np.ndarray) -> float:
    """(1/2pi) sum_j acos(q_j . q_{j+1}) (q_j x q_{j+1})^ . n, taken positive for a polygon
    facing the point; the polygon must lie above the receiver's plane."""
    q = np.asarray(poly, dtype=np.float64) - point
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    total = 0.0
    for j in range(len(q)):
        a, b = q[j], q[(j + 1) % len(q)]
        c = np.cross(a, b)
        s = np.linalg.norm(c)
        if s == 0.0:
            continue
        total += math.atan2(s, float(np.dot(a, b))) * float(np.dot(c / s, normal))
    return abs(total) / (2.0 * math.pi)


def _corner(a: float, b: float, h: float) -> float:
    x, y = a / h, b / h
    sx, sy = math.sqrt(1 + x * x), math.sqrt(1 + y * y)
    return (x / sx * math.atan(y / sx) + y / sy * math.atan(x / sy)) / (2.0 * math.pi)


def rectangle_form_factor(x0, x1, y0, y1, h) -> float:
    """Receiver at the origin facing +z, rectangle [x0, x1] x [y0, y1] at height h > 0."""
    return _corner(x1, y1, h) - _corner(x0, y1, h) - _corner(x1, y0, h) + _corner(x0, y0, h)


def layered_visible_form_factor(light_xy: np.ndarray, light_z: float, occluders: np.ndarray, point: np.ndarray) -> float:
    """Visible form factor of a horizontal light polygon (xy corners at height light_z)
    from ``point`` (normal +z) behind occluder triangles [N, 3, 3] with point_z < z < light_z."""
    visible = Polygon(light_xy)
    shadows = []
    for tri in occluders:
        t = (light_z - point[2]) / (tri[:, 2] - point[2])
        proj = point[:2] + (tri[:, :2] - point[:2]) * t[:, None]
        p = Polygon(proj)
        if p.area > 0:
            shadows.append(p)
    if shadows:
        visible = visible.difference(shapely.union_all(shadows))
    total = 0.0
    geoms = getattr(visible, "geoms", [visible])
    for g in geoms:
        if g.is_empty or g.area == 0:
            continue
        lift = lambda ring: np.c_[np.asarray(ring.coords)[:-1], np.full(len(ring.coords) - 1, light_z)]  # noqa: E731
        total += lambert_irradiance(lift(g.exterior), point, np.array([0.0, 0.0, 1.0]))
        for hole in g.interiors:
            total -= lambert_irradiance(lift(hole), point, np.array([0.0, 0.0, 1.0]))
    return total


def _ray_hits(origin, dirs, tri, tmax):
    """[M] bool: rays origin + t dirs, 0 < t < tmax, meet triangle tri (Moller-Trumbore)."""
    e1, e2 = tri[1] - tri[0], tri[2] - tri[0]
    pv = np.cross(dirs, e2)
    det = pv @ e1
    ok = np.abs(det) > 1e-14
    inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
    tv = origin - tri[0]
    u = (pv @ tv) * inv
    qv = np.cross(tv, e1)
    v = (dirs @ qv) * inv
    t = (qv @ e2) * inv
    return ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9) & (t < tmax * (1 - 1e-9))


def raycast_form_factor(triangles, light_faces, point, normal, skip=(), n=200) -> float:
    """Cosine-weighted visible solid angle / pi of the front sides of ``light_faces`` by
    midpoint quadrature on n^2 sub-triangles per face, each sample ray-cast against every
    triangle except the face itself and ``skip``."""
    tris = np.asarray(triangles, dtype=np.float64)
    total = 0.0
    # Barycentric centroids of the n^2 congruent sub-triangles.
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    up = (i + j) < n
    bu = np.r_[(i[up] + 1 / 3) / n, (i[(i + j) < n - 1] + 2 / 3) / n]
    bv = np.r_[(j[up] + 1 / 3) / n, (j[(i + j) < n - 1] + 2 / 3) / n]
    for f in light_faces:
        v0, v1, v2 = tris[f]
        nl = np.cross(v1 - v0, v2 - v0)
        area = 0.5 * np.linalg.norm(nl)
        nl = nl / np.linalg.norm(nl)
        ys = v0 + bu[:, None] * (v1 - v0) + bv[:, None] * (v2 - v0)
        d = ys - point
        r = np.linalg.norm(d, axis=1)
        w = d / r[:, None]
        cos_p = np.clip(w @ normal, 0, None)
        cos_l = np.clip(-(w @ nl), 0, None)
        vis = np.ones(len(ys), dtype=bool)
        for k, t in enumerate(tris):
            if k == f or k in skip:
                continue
            vis &= ~_ray_hits(point, d, t, 1.0)
        total += np.sum(cos_p * cos_l / (r * r) * vis) * (area / len(ys))
    return total / math.pi
