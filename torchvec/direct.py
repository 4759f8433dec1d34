"""Noise-free direct lighting from polygonal area lights: ``render(scene, mode="direct")``.

Paper §3.2 and Appendix A (a hybrid of per-pixel primary visibility and a few point-to-
region integrals per pixel) with §5.2 (shading from area lights, Eqs. 8-10, 14):

1. Primary visibility: the exact visible polygons of every pixel (``pixel_polygons``, the
   albedo mode's machinery), their vertices rebuilt differentiably from provenance, their
   areas and first moments integrated in image NDC.
2. Grouping (paper §3.2, after Wang et al. 2015): the visible pieces (convex polygons) of a
   pixel are put into at most ``MAX_GROUPS`` groups, see :func:`group_pixel_pieces` for the
   rule and why.
3. One shading point per group: the group's area-weighted centroid in image NDC, lifted
   onto the plane of the group's representative face along the camera ray through it.
   Its normal is that face's geometric normal, flipped toward the viewer for two-sided
   materials (one-sided materials seen from behind are black and are not shaded).
4. Shadow beams (``torchvec.shadow_beams.visible_light_polygons``, paper §5.2): the visible
   parts of the emitters as spherical polygons from each shading point, clipped to its
   horizon, expressed in the LTC shading frame (``shading_frame``).
5. Integrals, per member piece of the group with its face's own material parameters:
   Diffuse ``albedo * L * E`` with ``E = polygon_irradiance`` (the cosine integral / pi, so
   ``albedo / pi * integral of cos`` is ``albedo * E``); RoughConductor
   ``specular_reflectance * L * ggx_specular_integral`` (LTC, F = 1 as Mitsuba's
   ``material="none"``). Emitters wound counter-clockwise seen from the point give a
   negative signed integral (the shading package's convention), hence the sign flips below.
6. Pixel = sum over its pieces of area fraction x that piece's radiance, + the emitters seen
   directly (their front side only; radiance x coverage) + the background's share.

Everything after the engine's discrete answers (which polygons, which light fragments) is
differentiable torch, so one backward pass reaches mesh and light vertices (receivers and
occluders), light radiance, albedo, alpha, specular reflectance, camera and background.

Convention:
    As ``torchvec.render``: ``[H, W, 3]`` linear RGB, box-filtered pixels (the mean over
    each pixel's footprint), float64 if any float scene input is float64 else float32;
    computed in float64. Front faces: counter-clockwise winding, normal
    ``(v1 - v0) x (v2 - v0)`` (Mitsuba 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from .integrals import polygon_areas
from .pixel_beams import pixel_polygons
from .projection import project_scene
from .shading import ggx_specular_integral, polygon_irradiance, roughness_from_alpha, shading_frame

__all__ = [
    "MAX_GROUPS",
    "SurfaceTable",
    "group_pixel_pieces",
    "lift_to_planes",
    "polygon_moments",
    "render_direct",
    "surface_table",
]

#: At most this many shading points per pixel (paper §3.2).
MAX_GROUPS = 4

#: A face joins a group of its own object before any other: dot products of unit normals
#: differ by at most 2, so a bonus above 2 always wins.
_SAME_OBJECT_BONUS = 3.0
#: ... and the founder of its own face before any other of its object.
_SAME_FACE_BONUS = 6.0

# Material kinds per face in a SurfaceTable.
BLACK, DIFFUSE, GGX = 0, 1, 2

_IMAGE_WINDOW = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))


@dataclass
class SurfaceTable:
    """What the direct renderer needs to know per face of the scene geometry.

    Attributes:
        triangles: float64 ``[F, 3, 3]`` world space, differentiable (meshes, then lights).
        object_index: int64 ``[F]`` the object (mesh or light) each face belongs to.
        emitter: int64 ``[F]`` light index of emitting faces, else -1.
        kind: int64 ``[F]`` ``BLACK`` (no reflection), ``DIFFUSE`` or ``GGX``.
        two_sided: bool ``[F]``: shades both sides (the normal is flipped toward the viewer).
        albedo: float64 ``[F, 3]`` diffuse reflectance (0 where not diffuse).
        alpha: float64 ``[F]`` GGX alpha (1 where not GGX; unused there).
        specular: float64 ``[F, 3]`` GGX specular reflectance (0 where not GGX).
        radiance: float64 ``[F, 3]`` emitted radiance from the front side (0 where not emitting).
    """

    triangles: torch.Tensor
    object_index: torch.Tensor
    emitter: torch.Tensor
    kind: torch.Tensor
    two_sided: torch.Tensor
    albedo: torch.Tensor
    alpha: torch.Tensor
    specular: torch.Tensor
    radiance: torch.Tensor

    @property
    def num_faces(self) -> int:
        return self.triangles.shape[0]


def face_normals(triangles: torch.Tensor) -> torch.Tensor:
    """Unit geometric normals ``[F, 3]`` = normalize((v1 - v0) x (v2 - v0)) (front side)."""
    n = torch.linalg.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0], dim=1)
    return torch.nn.functional.normalize(n, dim=1)


def polygon_moments(vertices: torch.Tensor, offsets: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Signed areas ``[P]`` and first moments ``[P, 2]`` (area x centroid) of ragged polygons.

    The moment is the shoelace form ``1/6 sum (v_j + v_{j+1}) (v_j x v_{j+1})``, so a
    group's centroid is ``sum of moments / sum of areas`` over any set of polygons.
    Differentiable by autograd (areas through ``polygon_areas``' analytic backward).
    """
    area = polygon_areas(vertices, offsets)
    num = offsets.shape[0] - 1
    counts = offsets[1:] - offsets[:-1]
    poly = torch.repeat_interleave(torch.arange(num), counts, output_size=vertices.shape[0])
    nxt = torch.arange(1, vertices.shape[0] + 1)
    nonempty = counts > 0
    nxt[offsets[1:][nonempty] - 1] = offsets[:-1][nonempty]
    a, b = vertices, vertices[nxt]
    cross = a[:, 0] * b[:, 1] - b[:, 0] * a[:, 1]
    moment = torch.zeros(num, 2, dtype=vertices.dtype).index_add(0, poly, (a + b) * cross.unsqueeze(1)) / 6.0
    return area, moment


@dataclass
class PixelGroups:
    """Result of :func:`group_pixel_pieces`: the group of every entry (visible piece).

    Attributes:
        entry_group: int64 ``[E]`` group of each entry.
        group_seed: int64 ``[G]`` the entry that founded each group (its representative).
    """

    entry_group: torch.Tensor
    group_seed: torch.Tensor


def group_pixel_pieces(
    pixel: torch.Tensor,
    area: torch.Tensor,
    normal: torch.Tensor,
    obj: torch.Tensor,
    face: torch.Tensor,
    max_groups: int = MAX_GROUPS,
) -> PixelGroups:
    """Put the shaded visible pieces (convex polygons) of every pixel into at most ``max_groups`` groups.

    Rule: in each pixel, the ``max_groups`` pieces with the largest visible area found one
    group each (ties: the entry given first); every further piece joins the founder of its
    own face if there is one, else a founder on its own object with the nearest (oriented)
    normal, else the founder with the nearest normal.

    Why: a pixel's value is dominated by its largest pieces, so they get a shading point of
    their own, at their centroid (inside them: pieces are convex). Grouping pieces rather
    than faces spends the budget where visibility is complicated: a face is cut into
    several pieces only by occluders, i.e. at silhouettes and contact shadows, where its
    shading varies fastest within the pixel (paper §3.2 / App. A sample such pixels more,
    as MSAA does). In the rare pixel with more than ``max_groups`` pieces (a fine mesh's
    vertex, a silhouette), the small rest are mostly pieces of the same face or neighbouring
    triangles of the same smooth surface, where shading varies slowly with position and
    normal, so a shared shading point on the founder's plane is a close approximation (Wang
    et al. 2015 group pixel samples the same way, by object and normal). A pixel with at
    most ``max_groups`` pieces is shaded with no grouping error beyond one point per piece.

    Args:
        pixel: int64 ``[E]`` pixel of each entry (one entry = one visible piece).
        area: float ``[E]`` its visible area (only the order matters; not differentiated).
        normal: float ``[E, 3]`` its face's unit normal as it is shaded (oriented).
        obj: int64 ``[E]`` its face's object.
        face: int64 ``[E]`` its face.
        max_groups: positive int.

    Returns:
        :class:`PixelGroups`.
    """
    num = pixel.shape[0]
    if num == 0:
        empty = torch.zeros(0, dtype=torch.int64)
        return PixelGroups(empty, empty)
    by_area = torch.argsort(-area.detach(), stable=True)
    order = by_area[torch.argsort(pixel[by_area], stable=True)]
    sorted_pixel = pixel[order]
    _, counts = torch.unique_consecutive(sorted_pixel, return_counts=True)
    starts = torch.cumsum(counts, 0) - counts
    run = torch.repeat_interleave(torch.arange(counts.shape[0]), counts)
    rank = torch.empty(num, dtype=torch.int64)
    rank[order] = torch.arange(num) - starts[run]
    slot = torch.empty(num, dtype=torch.int64)
    slot[order] = run

    is_seed = rank < max_groups
    seeds = is_seed.nonzero().squeeze(1)
    entry_group = torch.full((num,), -1, dtype=torch.int64)
    entry_group[seeds] = torch.arange(seeds.shape[0])
    rest = (~is_seed).nonzero().squeeze(1)
    if rest.numel():
        # A pixel with a non-founder has all max_groups founders: the table row is full.
        table = torch.full((counts.shape[0], max_groups), -1, dtype=torch.int64)
        table[slot[seeds], rank[seeds]] = seeds
        cand = table[slot[rest]]  # [R, max_groups]
        n = normal.detach()
        score = (n[rest].unsqueeze(1) * n[cand]).sum(-1)
        score = score + _SAME_OBJECT_BONUS * (obj[rest].unsqueeze(1) == obj[cand]).to(score.dtype)
        score = score + _SAME_FACE_BONUS * (face[rest].unsqueeze(1) == face[cand]).to(score.dtype)
        best = cand.gather(1, score.argmax(1, keepdim=True)).squeeze(1)
        entry_group[rest] = entry_group[best]
    return PixelGroups(entry_group, seeds)


def camera_rays(ndc_xy: torch.Tensor, camera) -> torch.Tensor:
    """World-space directions ``[N, 3]`` of the camera rays through image NDC points ``[N, 2]``.

    Inverts ``Camera.camera_to_ndc``: local ``(x/z, y/z) = (-x_ndc / sx, y_ndc / sy)``.
    """
    sx, sy = camera.ndc_scale(torch.float64)
    local = torch.stack([-ndc_xy[:, 0] / sx, ndc_xy[:, 1] / sy, torch.ones_like(ndc_xy[:, 0])], 1)
    return local @ camera.frame(torch.float64)


def lift_to_planes(ndc_xy: torch.Tensor, triangles: torch.Tensor, camera) -> tuple[torch.Tensor, torch.Tensor]:
    """Points where the camera rays through ``ndc_xy [N, 2]`` meet the planes of ``triangles [N, 3, 3]``.

    Returns:
        ``(points [N, 3], ok [N])``; ``ok`` is False where the ray misses the plane in
        front of the camera (parallel or behind); those points are not meaningful.
        Differentiable in the NDC points, the triangles and the camera.
    """
    origin = camera.origin.to(torch.float64)
    ray = camera_rays(ndc_xy, camera)
    n = torch.linalg.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0], dim=1)
    denom = (n * ray).sum(1)
    num = (n * (triangles[:, 0] - origin)).sum(1)
    ok = (denom != 0) & torch.isfinite(num / denom.detach()) & (num / denom.detach() > 0)
    t = num / torch.where(ok, denom, torch.ones_like(denom))
    return origin + t.unsqueeze(1) * ray, ok


def _inside_convex(vertices: torch.Tensor, offsets: torch.Tensor, rows: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """bool ``[R]``: ``points[i]`` lies in (or on the boundary of) the convex CCW polygon ``rows[i]``."""
    vidx, off = _ragged_rows(offsets, rows)
    counts = off[1:] - off[:-1]
    owner = torch.repeat_interleave(torch.arange(rows.shape[0]), counts, output_size=vidx.shape[0])
    nxt = torch.arange(1, vidx.shape[0] + 1)
    nonempty = counts > 0
    nxt[off[1:][nonempty] - 1] = off[:-1][nonempty]
    v = vertices.detach()[vidx]
    edge = v[nxt] - v
    rel = points.detach()[owner] - v
    cross = edge[:, 0] * rel[:, 1] - edge[:, 1] * rel[:, 0]
    # Tolerance relative to the edge and the distance (a point on an edge is inside).
    outside = cross < -1e-9 * edge.norm(dim=1) * (rel.norm(dim=1) + edge.norm(dim=1))
    return torch.zeros(rows.shape[0], dtype=torch.bool).index_put((owner,), outside, accumulate=True).logical_not()


def _shading_centroids(vertices, offsets, rows, groups: PixelGroups, area, moment):
    """Image-NDC shading positions ``[G, 2]`` of the groups, and their founders' centroids.

    A group's position is the area-weighted centroid of its pieces (polygons ``rows``, with
    areas and first moments ``area``/``moment``) where that lies inside one of them;
    otherwise the founder piece's centroid (convex, so on it). A group's pieces need not
    form a convex region (an L around an occluder's corner), and a centroid on a hidden
    part (e.g. under the occluder, in its shadow) would not shade the visible surface.
    """
    num_groups = groups.group_seed.shape[0]

    def safe(a):
        return torch.where(a.detach() > 1e-300, a, torch.ones_like(a))

    seed = groups.group_seed
    seed_centroid = moment[seed] / safe(area[seed]).unsqueeze(1)
    g_area = torch.zeros(num_groups, dtype=torch.float64).index_add(0, groups.entry_group, area)
    g_moment = torch.zeros(num_groups, 2, dtype=torch.float64).index_add(0, groups.entry_group, moment)
    centroid = g_moment / safe(g_area).unsqueeze(1)
    inside = _inside_convex(vertices, offsets, rows, centroid[groups.entry_group])
    on_visible = torch.zeros(num_groups, dtype=torch.bool).index_put((groups.entry_group,), inside, accumulate=True)
    return torch.where(on_visible.unsqueeze(1), centroid, seed_centroid), seed_centroid


def _ragged_rows(offsets: torch.Tensor, rows: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Vertex indices and offsets of the polygons ``rows`` (repeats allowed) of a ragged array."""
    counts = offsets[1:][rows] - offsets[:-1][rows]
    new_off = torch.zeros(rows.shape[0] + 1, dtype=torch.int64)
    new_off[1:] = torch.cumsum(counts, 0)
    total = int(new_off[-1])
    owner = torch.repeat_interleave(torch.arange(rows.shape[0]), counts, output_size=total)
    index = offsets[:-1][rows][owner] + torch.arange(total) - new_off[:-1][owner]
    return index, new_off


def surface_table(scene) -> SurfaceTable:
    """Per-face materials and emission of ``scene`` for the direct renderer.

    Raises:
        NotImplementedError: a ``PointLight`` (direct mode integrates area lights only) or a
            perfect-mirror ``Conductor`` (needs reflected beams, paper §5.4), named.
        TypeError: a material of a type the direct renderer does not know, named.
    """
    from .lights import AreaLight, PointLight
    from .materials import Conductor, Diffuse, RoughConductor, TwoSided

    for i, light in enumerate(scene.lights):
        if isinstance(light, PointLight):
            raise NotImplementedError(
                f"mode='direct' integrates area lights only: scene.lights[{i}] ('{light.name}') is a PointLight"
            )
        if not isinstance(light, AreaLight):
            raise TypeError(f"scene.lights[{i}] must be an AreaLight, got {type(light).__name__}")
    geo = scene.geometry()
    f64 = torch.float64
    kind, two_sided, albedo, alpha, specular, radiance = [], [], [], [], [], []
    for o, item in enumerate(geo.objects):
        lo, hi = int(geo.face_offsets[o]), int(geo.face_offsets[o + 1])
        nf = hi - lo
        if nf == 0:
            continue
        mat = geo.materials[o]
        two = isinstance(mat, TwoSided)
        base = mat.material if two else mat
        zeros3 = torch.zeros(nf, 3, dtype=f64)
        a_rows, s_rows, al_rows, k = zeros3, zeros3, torch.ones(nf, dtype=f64), BLACK
        if isinstance(base, Diffuse):
            a_rows, k = base.face_albedo(nf).to(f64), DIFFUSE
        elif isinstance(base, RoughConductor):
            al_rows, s_rows, k = base.face_alpha(nf).to(f64), base.face_specular(nf).to(f64), GGX
        elif isinstance(base, Conductor):
            raise NotImplementedError(
                f"mode='direct' does not render the perfect mirror Conductor '{base.name}' of '{item.name}' "
                "(mirror reflections need reflected beams, paper §5.4); use a RoughConductor"
            )
        elif base is not None:
            raise TypeError(f"mode='direct' cannot shade material {type(base).__name__} of '{item.name}'")
        kind.append(torch.full((nf,), k, dtype=torch.int64))
        two_sided.append(torch.full((nf,), two, dtype=torch.bool))
        albedo.append(a_rows)
        alpha.append(al_rows)
        specular.append(s_rows)
        radiance.append(item.face_radiance().to(f64) if isinstance(item, AreaLight) else zeros3)
    return SurfaceTable(
        geo.triangles, geo.object_index, geo.emitter, torch.cat(kind), torch.cat(two_sided),
        torch.cat(albedo), torch.cat(alpha), torch.cat(specular), torch.cat(radiance),
    )


def _light_polygons(table: SurfaceTable, points, normals, own_face):
    # Imported here: the shadow-beam op is a separate part of the library (issue 4 part B).
    from .shadow_beams import visible_light_polygons

    return visible_light_polygons(table.triangles, table.emitter, points, normals, own_face)


def shade_members(
    table: SurfaceTable,
    points: torch.Tensor,
    normals: torch.Tensor,
    own_face: torch.Tensor,
    member_group: torch.Tensor,
    member_face: torch.Tensor,
    camera_origin: torch.Tensor,
) -> torch.Tensor:
    """Reflected radiance ``[M, 3]`` of member faces, each shaded at its group's point.

    Args:
        table: the scene's :class:`SurfaceTable`.
        points, normals: float64 ``[G, 3]`` shading points and unit oriented normals.
        own_face: int64 ``[G]`` the representative face of each group (not in its beams).
        member_group: int64 ``[M]`` group of each member; member_face: int64 ``[M]`` its face.
        camera_origin: float ``[3]``, for the view direction.

    Returns:
        float64 ``[M, 3]``: ``L_o`` of each member with its own material parameters.
    """
    num_groups, num_members = points.shape[0], member_face.shape[0]
    out = torch.zeros(num_members, 3, dtype=torch.float64)
    if num_groups == 0 or num_members == 0:
        return out
    light = _light_polygons(table, points, normals, own_face)
    if light.point.numel() == 0:
        return out
    view = camera_origin.to(torch.float64) - points
    frame, cos_view = shading_frame(normals, view)  # rows T1, T2, N per group
    counts = light.offsets[1:] - light.offsets[:-1]
    vert_point = torch.repeat_interleave(light.point, counts, output_size=light.directions.shape[0])
    local = torch.einsum("vij,vj->vi", frame[vert_point], light.directions.to(torch.float64))
    emitted = table.radiance[light.face]  # [P, 3]
    kind = table.kind[member_face]

    diffuse = (kind == DIFFUSE).nonzero().squeeze(1)
    if diffuse.numel():
        # Counter-clockwise seen from the point: the signed form factor is negative.
        form = -polygon_irradiance(local, light.offsets)  # [P]
        irradiance = torch.zeros(num_groups, 3, dtype=torch.float64).index_add(0, light.point, form.unsqueeze(1) * emitted)
        mf = member_face[diffuse]
        out = out.index_add(0, diffuse, table.albedo[mf] * irradiance[member_group[diffuse]])

    glossy = (kind == GGX).nonzero().squeeze(1)
    if glossy.numel():
        # One LTC integral per (member, light polygon of its group): the roughness is the
        # member's own, the frame and view are the group's.
        by_point = torch.argsort(light.point, stable=True)
        per_group = torch.bincount(light.point, minlength=num_groups)
        group_start = torch.cumsum(per_group, 0) - per_group
        g = member_group[glossy]
        n_pairs = per_group[g]
        pair_off = torch.cumsum(n_pairs, 0) - n_pairs
        total = int(n_pairs.sum())
        if total:
            pair_member = torch.repeat_interleave(torch.arange(glossy.shape[0]), n_pairs, output_size=total)
            within = torch.arange(total) - pair_off[pair_member]
            pair_poly = by_point[group_start[g][pair_member] + within]
            vidx, poff = _ragged_rows(light.offsets, pair_poly)
            mf = member_face[glossy][pair_member]
            rough = roughness_from_alpha(table.alpha[mf])
            spec = -ggx_specular_integral(local[vidx], poff, rough, cos_view[g][pair_member], f0=1.0)
            radiance = torch.zeros(glossy.shape[0], 3, dtype=torch.float64).index_add(
                0, pair_member, spec.unsqueeze(1) * emitted[pair_poly]
            )
            out = out.index_add(0, glossy, table.specular[member_face[glossy]] * radiance)
    return out


def render_direct(scene, *, tile: int = 16, split_penetrating: bool = True) -> torch.Tensor:
    """Direct-lighting image ``[H * W, 3]`` float64 of a validated ``scene``.

    See the module docstring for the method; ``torchvec.render(scene, mode="direct")`` is
    the public entry point (input checks, reshape and output dtype).
    """
    # Imported here: render imports this module for its "direct" branch.
    from .render import _rebuild_vertices

    table = surface_table(scene)
    camera = scene.camera
    width, height = camera.width, camera.height
    num_pixels = width * height
    background = scene.background.to(torch.float64)
    color = torch.zeros(num_pixels, 3, dtype=torch.float64)
    cover = torch.zeros(num_pixels, dtype=torch.float64)
    # Rows of scene.geometry() (meshes, then area lights), as the table's.
    proj = project_scene(scene)
    ndc, source = proj.triangles, proj.global_face
    if ndc.shape[0]:
        polys = pixel_polygons(ndc.detach(), width, height, tile=tile, split_penetrating=split_penetrating)
        window = torch.tensor(_IMAGE_WINDOW, dtype=torch.float64)
        verts = _rebuild_vertices(polys, ndc, window, min(2.0 / width, 2.0 / height))
        pixel_area = (2.0 / width) * (2.0 / height)
        area, moment = polygon_moments(verts, polys.offsets)
        fg = (polys.triangle >= 0).nonzero().squeeze(1)
        pixel = polys.pixel[fg]
        face = source[polys.triangle[fg]]
        weight = area[fg] / pixel_area
        cover = cover.index_add(0, pixel, weight)

        tris = table.triangles
        normal = face_normals(tris)
        origin = camera.origin.to(torch.float64)
        facing = ((normal * (origin - tris[:, 0])).sum(1) > 0).detach()  # front side toward the camera

        # Emitters seen directly: their radiance by coverage, from the front side only.
        lit = facing[face] & (table.emitter[face] >= 0)
        color = color.index_add(0, pixel[lit], weight[lit].unsqueeze(1) * table.radiance[face[lit]])

        # Reflection: one entry per visible piece that reflects toward the camera.
        shaded = (table.kind[face] != BLACK) & (facing[face] | table.two_sided[face])
        if bool(shaded.any()):
            rows = fg[shaded]
            e_pixel, e_face = pixel[shaded], face[shaded]
            e_area, e_moment = area[rows], moment[rows]
            sign = torch.where(facing, 1.0, -1.0).to(torch.float64)
            oriented = normal * sign.unsqueeze(1)  # toward the viewer (only two-sided faces flip)
            groups = group_pixel_pieces(e_pixel, e_area, oriented[e_face], table.object_index[e_face], e_face)
            centroid, seed_centroid = _shading_centroids(verts, polys.offsets, rows, groups, e_area, e_moment)
            rep = e_face[groups.group_seed]
            points, ok = lift_to_planes(centroid, tris[rep], camera)
            if not bool(ok.all()):
                # A group centroid off the founder's face can miss its plane (grazing view);
                # the founder piece's own centroid is on the face, so its ray always hits.
                seed_points, _ = lift_to_planes(seed_centroid, tris[rep], camera)
                points = torch.where(ok.unsqueeze(1), points, seed_points)
            radiance = shade_members(table, points, oriented[rep], rep, groups.entry_group, e_face, origin)
            color = color.index_add(0, e_pixel, weight[shaded].unsqueeze(1) * radiance)

    # The visible polygons tile each pixel, so the background's share is 1 - coverage.
    return color + (1.0 - cover).unsqueeze(1) * background
