"""Noise-free direct lighting from polygonal area lights: ``render(scene, mode="direct")``.

Paper §3.2 and Appendix A (a hybrid of per-pixel primary visibility and a few point-to-
region integrals per pixel) with §5.2 (shading from area lights, Eqs. 8-10, 14):

1. Primary visibility: the exact visible polygons of every pixel (``pixel_polygons``, the
   albedo mode's machinery), their vertices rebuilt differentiably from provenance, their
   areas and first moments integrated in image NDC.
2. Grouping (paper §3.2, after Wang et al. 2015): the visible pieces (convex polygons) of a
   pixel are put into at most ``MAX_GROUPS`` groups (``torchvec.pixel_groups``, which says
   the rule and why).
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
7. Refinement (beyond the paper, ``torchvec.subpixel.Refinement``): a fraction of the pixels
   whose image from step 6 bends most are shaded again, their pieces cut along a sub-grid
   of the pixel (2x2 by default, 4x4 for the most curved tenth of them) and grouped and
   shaded per cell; their step-6 share is replaced.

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

from . import progress
from .closed_meshes import closed_surface_ids, interior_boxes
from .mesh_adjacency import face_neighbors, weld_corners
from .pixel_beams import pixel_polygons
from .pixel_groups import (
    MAX_GROUPS,
    group_pixel_pieces,
    lift_to_planes,
    polygon_moments,
    ragged_rows,
    shading_centroids,
)
from .projection import project_scene
from .shading import (
    ggx_specular_integral,
    roughness_from_alpha,
    shading_frame,
    vector_irradiance,
)
from .subpixel import Refinement, curved_pixels, split_into_cells

__all__ = ["MAX_GROUPS", "SurfaceTable", "render_direct", "shade_members", "surface_table"]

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
        closed: int64 ``[F]`` closed-surface ids (:func:`torchvec.closed_meshes.closed_surface_ids`),
            which let shadow beams leave out the front half of closed occluders.
        neighbors: int64 ``[F, 3]`` the face across each edge
            (:func:`torchvec.mesh_adjacency.face_neighbors`), which lets shadow beams cut
            out only the occluders along the outline of their union.
        interior: float64 ``[M, 12]`` boxes inside the closed surfaces
            (:func:`torchvec.closed_meshes.interior_boxes`), which settle wholly shadowed
            beams before they are made.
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
    closed: torch.Tensor
    neighbors: torch.Tensor
    interior: torch.Tensor

    @property
    def num_faces(self) -> int:
        return self.triangles.shape[0]


def face_normals(triangles: torch.Tensor) -> torch.Tensor:
    """Unit geometric normals ``[F, 3]`` = normalize((v1 - v0) x (v2 - v0)) (front side)."""
    n = torch.linalg.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0], dim=1)
    return torch.nn.functional.normalize(n, dim=1)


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
    corners = weld_corners(geo.triangles)  # one weld for both tables below
    closed = closed_surface_ids(geo.triangles, geo.face_offsets, corner_ids=corners)
    return SurfaceTable(
        geo.triangles, geo.object_index, geo.emitter, torch.cat(kind), torch.cat(two_sided),
        torch.cat(albedo), torch.cat(alpha), torch.cat(specular), torch.cat(radiance),
        closed, face_neighbors(geo.triangles, corner_ids=corners), interior_boxes(geo.triangles, closed),
    )


def _light_polygons(table: SurfaceTable, points, normals, own_face):
    # Imported here: the shadow-beam op is a separate part of the library (issue 4 part B).
    from .shadow_beams import visible_light_polygons

    return visible_light_polygons(table.triangles, table.emitter, points, normals, own_face, closed=table.closed,
                                  neighbors=table.neighbors, interior_boxes=table.interior)


# Unit directions this close below the horizon are vertices made on it (see _snap_to_horizon).
_HORIZON_SNAP = 1e-12


def _snap_to_horizon(local: torch.Tensor) -> torch.Tensor:
    """Light polygon vertices ``[V, 3]`` in their points' frames, with the horizon's own
    vertices put back on it.

    visible_light_polygons clips each light polygon to its point's horizon, but in the
    shading frame the vertices of that clip come out a few 1e-17 either side of z = 0 (the
    frame's and the clip's rounding), and one below would make the LTC's horizon clips
    run again over all polygons, for nothing (for diffuse shading, before it moved to
    world directions, that was 0.3 s of a 512^2 forward pass, 0.7 s with gradients).
    Those vertices lie on the horizon whatever the parameters, so z = 0 is their exact
    value, and its zero gradient their exact gradient; a light corner within 1e-12 of the
    horizon loses a gradient of that order.
    """
    z = local[:, 2]
    barely_below = (z < 0) & (z >= -_HORIZON_SNAP)
    if not bool(barely_below.any()):
        return local
    return torch.cat([local[:, :2], torch.where(barely_below, torch.zeros_like(z), z).unsqueeze(1)], 1)


def shade_members(
    table: SurfaceTable,
    points: torch.Tensor,
    normals: torch.Tensor,
    own_face: torch.Tensor,
    member_group: torch.Tensor,
    member_face: torch.Tensor,
    camera_origin: torch.Tensor,
    member_normals: torch.Tensor | None = None,
) -> torch.Tensor:
    """Reflected radiance ``[M, 3]`` of member faces, each shaded at its group's point.

    Args:
        table: the scene's :class:`SurfaceTable`.
        points, normals: float64 ``[G, 3]`` shading points and unit oriented normals.
        own_face: int64 ``[G]`` the representative face of each group (not in its beams).
        member_group: int64 ``[M]`` group of each member; member_face: int64 ``[M]`` its face.
        camera_origin: float ``[3]``, for the view direction.
        member_normals: optional float64 ``[M, 3]`` unit oriented normals of the members'
            faces. Diffuse members are then shaded with their own normal (below), not
            their group's.

    Diffuse members with their own normal: Lambert's contour formula is linear in the
    normal, ``E(n) = n . F`` with F the vector form factor of the visible light, as long as
    the light lies above the horizon of ``n``. So each group gets F (per colour) and each
    member ``n_m . F``: exact for the group's visible light, wherever the member's normal
    differs from the founder's (a faceted surface: several faces in one pixel). A member
    tilted so far that some light vertex could fall below its horizon (tilt above the
    light's lowest elevation over the group's horizon) keeps the group's ``n . F``.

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
    directions = light.directions.to(torch.float64)
    emitted = table.radiance[light.face]  # [P, 3]
    kind = table.kind[member_face]

    diffuse = (kind == DIFFUSE).nonzero().squeeze(1)
    if diffuse.numel():
        # Lambert's vector form factor is a vector: integrated over the world directions
        # (already clipped to each point's horizon) and then turned into each group's
        # frame, it is the same as integrated in that frame, for a rotation per polygon
        # instead of one per vertex (512^2: 0.6 s of the backward pass went to those).
        # Counter-clockwise seen from the point: the signed form factor is negative.
        world = -vector_irradiance(directions, light.offsets)  # [P, 3]
        if member_normals is None:
            form, vector = (world * frame[light.point, 2]).sum(-1), None  # [P]: the normal's component
        else:
            vector = torch.einsum("pij,pj->pi", frame[light.point], world)  # [P, 3] in each group's frame
            form = vector[:, 2]
        irradiance = torch.zeros(num_groups, 3, dtype=torch.float64).index_add(0, light.point, form.unsqueeze(1) * emitted)
        mf, mg = member_face[diffuse], member_group[diffuse]
        member_irradiance = irradiance[mg]
        if member_normals is not None:
            # Elevation of each light vertex over its group's horizon (unit directions).
            elevation = (directions.detach() * frame[vert_point, 2].detach()).sum(-1)
            member_irradiance = _own_normal_irradiance(elevation, light, vert_point, vector, emitted, frame,
                                                       member_normals[diffuse], mg, member_irradiance)
        out = out.index_add(0, diffuse, table.albedo[mf] * member_irradiance)

    glossy = (kind == GGX).nonzero().squeeze(1)
    if glossy.numel():
        local = _snap_to_horizon(torch.einsum("vij,vj->vi", frame[vert_point], directions))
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
            vidx, poff = ragged_rows(light.offsets, pair_poly)
            mf = member_face[glossy][pair_member]
            rough = roughness_from_alpha(table.alpha[mf])
            spec = -ggx_specular_integral(local[vidx], poff, rough, cos_view[g][pair_member], f0=1.0)
            radiance = torch.zeros(glossy.shape[0], 3, dtype=torch.float64).index_add(
                0, pair_member, spec.unsqueeze(1) * emitted[pair_poly]
            )
            out = out.index_add(0, glossy, table.specular[member_face[glossy]] * radiance)
    return out


# How far (sine) every light vertex must rise above a member's horizon for its own normal.
_OWN_NORMAL_MARGIN = 1e-12


def _own_normal_irradiance(elevation, light, vert_point, vector, emitted, frame, normals, group, fallback):
    """Irradiance ``[M, 3]`` of members with unit normals ``normals [M, 3]`` (world) from
    their groups' light polygons (``elevation``: sine of each light vertex's elevation over
    the horizon of its group ``vert_point``; ``vector``: the polygons' vector form factors
    ``[P, 3]`` in their groups' frames, z = the form factor), ``n . F`` where every light
    vertex is above the member's horizon, else
    ``fallback`` (see :func:`shade_members`)."""
    num_groups = frame.shape[0]
    per_group = torch.zeros(num_groups, 3, 3, dtype=torch.float64).index_add(
        0, light.point, vector.unsqueeze(2) * emitted.unsqueeze(1))  # [G, axis, colour]
    n_local = torch.einsum("mij,mj->mi", frame[group], normals)
    # Lowest elevation of the group's light vertices (unit directions) over its horizon.
    lowest = torch.ones(num_groups, dtype=torch.float64).scatter_reduce(
        0, vert_point, elevation, reduce="amin")
    tilt_sin = (1.0 - n_local[:, 2].detach().clamp(-1.0, 1.0) ** 2).clamp_min(0.0).sqrt()
    # Strictly below, by a margin: where the light touches the horizon (lowest ~ 0, a few
    # 1e-17 either side after rounding) and the member's normal is the group's (tilt 0, a
    # coplanar face), any tilt at all puts light below the member's horizon, so the
    # fallback is what the image does around there and its gradient is the one to take.
    # Without the margin, rounding picked either, with different gradients (the
    # subdivided cow, 4 coplanar faces per original face: ~1000 of 37k entries).
    above = (n_local[:, 2].detach() > 0.0) & (tilt_sin < lowest[group] - _OWN_NORMAL_MARGIN)
    own = torch.einsum("mi,mic->mc", n_local, per_group[group])
    return torch.where(above.unsqueeze(1), own, fallback)


# Shading points per batch of the first pass: bounds the memory of their shadow beams
# (a 256^2 render of the benchmark cow held 1.7 GB at its peak in one batch; it grows with
# the pixel count, so a 1024^2 one would not fit this 24 GB machine).
_GROUPS_PER_BATCH = 1 << 16


def _shade_groups_in_batches(table, points, normals, own_face, member_group, member_face, origin, member_normals):
    """:func:`shade_members` over batches of consecutive groups (with their members)."""
    num_groups = points.shape[0]
    # Progress in shading points: the shadow beams advance it chunk by chunk, and each
    # batch settles its count (a batch may trace fewer points than it has).
    report = progress.current()
    if report is not None:
        report.add_total(num_groups)
        start = report.done
    if num_groups <= _GROUPS_PER_BATCH:
        out = shade_members(table, points, normals, own_face, member_group, member_face, origin, member_normals)
        if report is not None:
            report.reach(start + num_groups)
        return out
    out = torch.zeros(member_face.shape[0], 3, dtype=torch.float64)
    for g0 in range(0, num_groups, _GROUPS_PER_BATCH):
        g1 = min(num_groups, g0 + _GROUPS_PER_BATCH)
        members = ((member_group >= g0) & (member_group < g1)).nonzero().squeeze(1)
        part = shade_members(table, points[g0:g1], normals[g0:g1], own_face[g0:g1], member_group[members] - g0,
                             member_face[members], origin, member_normals[members])
        out = out.index_add(0, members, part)
        if report is not None:
            report.reach(start + g1)
    return out


def _shade_pieces(table, verts, offsets, rows, key, area, moment, face, oriented, camera, origin):
    """Reflected radiance ``[E, 3]`` of visible pieces (``rows`` of ``verts``/``offsets``, of
    faces ``face``), grouped per ``key`` (a pixel or a sub-cell) and shaded at one point per
    group, lifted onto the group founder's plane."""
    groups = group_pixel_pieces(key, area, oriented[face], table.object_index[face], face)
    centroid, seed_centroid = shading_centroids(verts, offsets, rows, groups, area, moment)
    rep = face[groups.group_seed]
    points, ok = lift_to_planes(centroid, table.triangles[rep], camera)
    if not bool(ok.all()):
        # A group centroid off the founder's face can miss its plane (grazing view);
        # the founder piece's own centroid is on the face, so its ray always hits.
        seed_points, _ = lift_to_planes(seed_centroid, table.triangles[rep], camera)
        points = torch.where(ok.unsqueeze(1), points, seed_points)
    return _shade_groups_in_batches(table, points, oriented[rep], rep, groups.entry_group, face, origin,
                                    oriented[face])


# Sub-cells per batch of refined pixels: bounds the memory of their shadow beams (a 256^2
# HIGH_QUALITY render peaked at 6.9 GB when all went at once; a 512^2 one would not fit).
_CELLS_PER_BATCH = 1 << 17


def _shade_cells(table, verts, offsets, rows, pixel, face, oriented, camera, origin, width, height, num_pixels, k):
    """Reflected radiance ``[num_pixels, 3]`` of the pieces ``rows`` (in pixels ``pixel``,
    of faces ``face``), each cut along its pixel's ``k x k`` sub-grid and shaded per cell
    group, in batches of whole pixels (a cell's pieces are grouped together)."""
    order = torch.argsort(pixel, stable=True)
    rows, pixel, face = rows[order], pixel[order], face[order]
    out = torch.zeros(num_pixels, 3, dtype=torch.float64)
    per_batch = max(1, _CELLS_PER_BATCH // (k * k))
    start = 0
    while start < rows.shape[0]:
        end = min(rows.shape[0], start + per_batch)
        if end < rows.shape[0]:  # up to the end of that pixel
            end = int(torch.searchsorted(pixel, pixel[end - 1], right=True))
        sl = slice(start, end)
        out = out + _shade_cell_batch(table, verts, offsets, rows[sl], pixel[sl], face[sl], oriented, camera, origin,
                                      width, height, num_pixels, k)
        start = end
    return out


def _shade_cell_batch(table, verts, offsets, rows, pixel, face, oriented, camera, origin, width, height, num_pixels, k):
    """:func:`_shade_cells` for one batch of whole pixels."""
    vidx, off = ragged_rows(offsets, rows)
    sub_v, sub_off, src, cell = split_into_cells(verts[vidx], off, pixel, width, height, k)
    out = torch.zeros(num_pixels, 3, dtype=torch.float64)
    if src.numel() == 0:
        return out
    area, moment = polygon_moments(sub_v, sub_off)
    radiance = _shade_pieces(table, sub_v, sub_off, torch.arange(src.shape[0]), cell, area, moment, face[src], oriented,
                             camera, origin)
    pixel_area = (2.0 / width) * (2.0 / height)
    return out.index_add(0, pixel[src], (area / pixel_area).unsqueeze(1) * radiance)


def render_direct(scene, *, tile: int = 16, split_penetrating: bool = True, refine: Refinement = Refinement()) -> torch.Tensor:
    """Direct-lighting image ``[H * W, 3]`` float64 of a validated ``scene``.

    See the module docstring for the method; ``torchvec.render(scene, mode="direct")`` is
    the public entry point (input checks, reshape and output dtype). ``refine``: which
    pixels are shaded again at sub-pixel points (:class:`torchvec.subpixel.Refinement`);
    a zero fraction shades every pixel once.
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
        progress.begin("visibility", 1)
        polys = pixel_polygons(ndc.detach(), width, height, tile=tile, split_penetrating=split_penetrating)
        progress.advance(1)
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
            progress.begin("shading")
            radiance = _shade_pieces(table, verts, polys.offsets, rows, e_pixel, e_area, e_moment, e_face, oriented,
                                     camera, origin)
            contribution = weight[shaded].unsqueeze(1) * radiance
            color = color.index_add(0, e_pixel, contribution)
            share = refine.share(width, height)
            if share > 0.0:
                image = color + (1.0 - cover).unsqueeze(1) * background
                # Most curved first: the top share of the chosen pixels gets the finer grid.
                ranked = curved_pixels(image, width, height, share)
                tier = torch.zeros(num_pixels, dtype=torch.int64)
                tier[ranked] = 1
                tier[ranked[: int(ranked.shape[0] * refine.fine_fraction + 1e-9)]] = 2
                progress.begin("refining")
                for level, k in ((1, refine.cells), (2, refine.fine_cells)):
                    again = (tier[e_pixel] == level).nonzero().squeeze(1)
                    if again.numel() == 0:
                        continue
                    # Their one-point-per-group share out, the sub-cells' in.
                    color = color.index_add(0, e_pixel[again], -contribution[again])
                    color = color + _shade_cells(table, verts, polys.offsets, rows[again], e_pixel[again],
                                                 e_face[again], oriented, camera, origin, width, height, num_pixels, k)

    # The visible polygons tile each pixel, so the background's share is 1 - coverage.
    return color + (1.0 - cover).unsqueeze(1) * background
