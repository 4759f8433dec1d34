"""Numpy oracles for direct lighting (independent of torchvec's camera, engine and shading).

* ``camera_rays``: pinhole rays from Mitsuba's ``perspective`` definition (look-at frame,
  horizontal fov), written out here again rather than taken from ``torchvec.camera``.
* ``nearest_hits``: brute-force ray casting (Moller-Trumbore) against all triangles.
* ``form_factor``: Lambert's contour formula (paper Eq. 10) for a polygon above the horizon.
* ``rectangle_form_factor``: the textbook closed form for a point under a parallel rectangle.
* ``mc_form_factor``: stratified Monte Carlo over emitter triangles with shadow rays.
"""

from __future__ import annotations

import math

import numpy as np


def camera_rays(origin, target, up, fov_x_deg: float, width: int, height: int, ndc_xy: np.ndarray):
    """World directions ``[N, 3]`` (unnormalised) of the camera rays through image NDC ``[N, 2]``."""
    origin, target, up = (np.asarray(v, dtype=np.float64) for v in (origin, target, up))
    fwd = target - origin
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    right /= np.linalg.norm(right)
    true_up = np.cross(right, fwd)
    tx = math.tan(math.radians(fov_x_deg) / 2)
    ty = tx * height / width
    return fwd + ndc_xy[:, :1] * tx * right + ndc_xy[:, 1:2] * ty * true_up


def pixel_samples(width: int, height: int, n: int):
    """``n x n`` stratified sample centres per pixel: ``(ndc [W*H*n*n, 2], pixel [W*H*n*n])``."""
    u = (np.arange(n) + 0.5) / n
    rows, cols, su, sv = np.meshgrid(np.arange(height), np.arange(width), u, u, indexing="ij")
    x = -1 + 2 * (cols + su) / width
    y = 1 - 2 * (rows + sv) / height
    return np.stack([x.ravel(), y.ravel()], 1), (rows * width + cols).ravel()


def nearest_hits(origin, dirs: np.ndarray, tris: np.ndarray, chunk: int = 4096):
    """Nearest hit per ray: ``(face [N] or -1, t [N])``; rays ``origin + t dirs``, t > 0."""
    origin = np.asarray(origin, dtype=np.float64)
    face = np.full(dirs.shape[0], -1)
    best = np.full(dirs.shape[0], np.inf)
    e1, e2 = tris[:, 1] - tris[:, 0], tris[:, 2] - tris[:, 0]
    s = origin - tris[:, 0]
    for lo in range(0, dirs.shape[0], chunk):
        d = dirs[lo:lo + chunk, None, :]
        p = np.cross(d, e2[None])
        det = (p * e1[None]).sum(-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / det
            u = (s[None] * p).sum(-1) * inv
            q = np.cross(s, e1)[None]
            v = (d * q).sum(-1) * inv
            t = (e2[None] * q).sum(-1) * inv
        hit = (np.abs(det) > 1e-14) & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-12)
        t = np.where(hit, t, np.inf)
        k = t.argmin(1)
        tk = t[np.arange(t.shape[0]), k]
        face[lo:lo + chunk] = np.where(np.isfinite(tk), k, -1)
        best[lo:lo + chunk] = tk
    return face, best


def clip_to_horizon(q: np.ndarray, normal) -> np.ndarray:
    """Sutherland-Hodgman: the part of the polygon ``q [n, 3]`` (relative to the point) with ``q . normal >= 0``."""
    s = q @ np.asarray(normal)
    out = []
    for j in range(len(q)):
        a, b, sa, sb = q[j], q[(j + 1) % len(q)], s[j], s[(j + 1) % len(q)]
        if sa >= 0:
            out.append(a)
        if (sa > 0 > sb) or (sa < 0 < sb):
            out.append((sb * a - sa * b) / (sb - sa))
    return np.array(out).reshape(-1, 3)


def form_factor(point, normal, polygon: np.ndarray) -> float:
    """(1/pi) * integral of cos over the polygon ``[n, 3]`` seen from ``point``, clipped to the horizon."""
    normal = np.asarray(normal)
    q = clip_to_horizon(polygon - np.asarray(point), normal)
    if len(q) < 3:
        return 0.0
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    total = 0.0
    for j in range(len(q)):
        a, b = q[j], q[(j + 1) % len(q)]
        c = np.cross(a, b)
        length = np.linalg.norm(c)
        if length > 0:
            total += math.acos(np.clip(a @ b, -1, 1)) * (c @ normal) / length
    return abs(total) / (2 * math.pi)


def rectangle_form_factor(px: float, py: float, h: float, x0: float, x1: float, y0: float, y1: float) -> float:
    """Point at (px, py, 0), normal +z, under the rectangle ``[x0, x1] x [y0, y1]`` at height h."""

    def corner(x, y):  # rectangle [0, x] x [0, y] with a corner above the point (signed)
        X, Y = x / h, y / h
        sx, sy = math.sqrt(1 + X * X), math.sqrt(1 + Y * Y)
        return (X / sx * math.atan(Y / sx) + Y / sy * math.atan(X / sy)) / (2 * math.pi)

    return corner(x1 - px, y1 - py) - corner(x0 - px, y1 - py) - corner(x1 - px, y0 - py) + corner(x0 - px, y0 - py)


def mc_form_factor(point, normal, light_tris: np.ndarray, occluders: np.ndarray, n: int = 128) -> np.ndarray:
    """Per light triangle, (1/pi) * integral of cos x visibility, by stratified sampling.

    ``n x n`` strata per triangle (square-to-triangle map), shadow rays against ``occluders``.
    Returns ``[L]``.
    """
    point, normal = np.asarray(point), np.asarray(normal)
    u = (np.arange(n) + 0.5) / n
    a, b = np.meshgrid(u, u, indexing="ij")
    a, b = a.ravel(), b.ravel()
    su = np.sqrt(a)
    w0, w1, w2 = 1 - su, su * (1 - b), su * b
    out = np.zeros(len(light_tris))
    for k, tri in enumerate(light_tris):
        y = w0[:, None] * tri[0] + w1[:, None] * tri[1] + w2[:, None] * tri[2]
        d = y - point
        r2 = (d * d).sum(1)
        r = np.sqrt(r2)
        ln = np.cross(tri[1] - tri[0], tri[2] - tri[0])
        area = 0.5 * np.linalg.norm(ln)
        ln = ln / np.linalg.norm(ln)
        cos_x = np.clip(d @ normal / r, 0, None)
        cos_y = np.clip(-(d @ ln) / r, 0, None)
        vis = np.ones(len(d), dtype=bool)
        if len(occluders):
            face, t = nearest_hits(point, d, occluders)
            vis = ~((face >= 0) & (t < 1 - 1e-9))
        out[k] = (cos_x * cos_y / r2 * vis).mean() * area / math.pi
    return out
