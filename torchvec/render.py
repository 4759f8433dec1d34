"""Exact, anti-aliased and differentiable primary visibility: ``render`` and ``Renderer``.

Paper §5.1 (Eq. 6, 7): a pixel's value is the integral of the visible surface colour over
the pixel, which for constant colour per polygon is ``sum_k c_k Area(p_k)`` over the pixel's
visible polygons. Paper §5.5: derivatives come from differentiating that expression. Here
the split is explicit: the C++ op (``torchvec.pixel_beams.pixel_polygons``) decides the
*topology* on detached input and reports each vertex's provenance; torch rebuilds the
vertices from provenance on the differentiable NDC triangles
(``torchvec.rebuild.rebuild_vertices``, a fused C++ kernel computing what
``torchvec.provenance.recompute_vertices`` computes), integrates areas with an analytic backward
(``torchvec.integrals.polygon_areas``) and scatters them into pixels. One backward pass gives
the gradient with respect to every vertex, albedo and camera parameter at once.

Convention:
    Images are ``[H, W, 3]`` linear RGB, row 0 at the top, column 0 at the left, with the
    pixel footprints of ``torchvec.camera`` (Mitsuba 3 ``perspective`` + ``box`` filter): a
    pixel's value is the *mean* over its footprint, i.e. the exact area-weighted sum of the
    albedo of the visible surfaces plus the background's share. Output dtype is float64
    when any float input of the scene (vertices, albedo, camera origin/target/up/fov,
    background) is float64, else float32; the computation itself is float64.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import torch

from . import progress as _progress
from .integrals import polygon_areas
from .pixel_beams import pixel_polygons
from .projection import ProjectedTriangles, project_scene
# _lines: the one definition of a provenance line's coefficients (torchvec.provenance).
from .provenance import CROSSING, WINDOW_CORNER, _lines, recompute_vertices
from .rebuild import rebuild_vertices
from .scene import Scene
from .subpixel import Refinement
from .triangles import TriangleSet

__all__ = ["ProvenanceMismatchWarning", "RenderResult", "Renderer", "render"]

MODES = ("albedo", "direct")

_IMAGE_WINDOW = ((-1.0, -1.0), (1.0, -1.0), (1.0, 1.0), (-1.0, 1.0))


@dataclass
class RenderResult:
    """Image and auxiliary outputs (AOVs) of :func:`render` with ``aovs=True``.

    Attributes:
        image: float ``[H, W, 3]``, as :func:`render` returns.
        coverage: float ``[H, W]`` in ``[0, 1]``: the fraction of each pixel covered by
            scene surfaces (a differentiable foreground mask), same dtype as ``image``.
        mesh_id: int64 ``[H, W]``: object of the dominant face: an index into
            ``scene.meshes``, or ``len(scene.meshes) + i`` for the area light ``scene.lights[i]``.
        face_id: int64 ``[H, W]``: face index within that object.
        triangle_id: int64 ``[H, W]``: the dominant face as a global index over all faces
            of the scene, meshes then area lights (``scene.face_offsets()[mesh_id] + face_id``).

    The *dominant* face of a pixel is the one with the largest visible area in it, the
    background competing as a candidate of its own; ids are ``-1`` where the background
    wins (so a pixel less than half covered by one face may read ``-1``). Ties go to the
    smallest global face index (background first). Ids are not differentiable.
    """

    image: torch.Tensor
    coverage: torch.Tensor
    mesh_id: torch.Tensor
    face_id: torch.Tensor
    triangle_id: torch.Tensor


class ProvenanceMismatchWarning(RuntimeWarning):
    """Some vertices rebuilt from provenance disagree with the engine's own positions."""


#: A rebuilt vertex this close (image NDC) to the engine's is accepted at once. The engine
#: rounds to 2^-30 (~1e-9), so this holds except at crossings of nearly parallel lines,
#: whose rebuilt position moves as 1/sin(angle) along them.
PROVENANCE_TOLERANCE = 1e-7

#: Beyond that, the engine's vertex must lie within PROVENANCE_TOLERANCE of both lines its
#: provenance names (a well-conditioned test at any angle), and the rebuilt one within
#: this fraction of a pixel of it (ill-conditioned crossings farther away add nothing but
#: a sliver's worth of area and a huge, useless gradient).
PROVENANCE_FAR_FRACTION = 1e-2


def _distance_to_named_lines(prov, points, tris, window, grid):
    """Largest distance ``[M]`` from ``points [M, 2]`` to the lines their provenance names.

    Triangle vertices and window corners are points, not lines: their distance is to the
    point itself. Degenerate lines (zero normal) give inf.
    """
    out = torch.full((prov.shape[0],), torch.inf, dtype=points.dtype)
    rebuilt = recompute_vertices(prov, tris, window, grid=grid)
    out = torch.where(prov[:, 0] != CROSSING, (rebuilt - points).abs().amax(1), out)
    cross = (prov[:, 0] == CROSSING).nonzero().squeeze(1)
    if cross.numel():
        rows = prov[cross]
        p = torch.cat([points[cross], torch.ones_like(points[cross, :1])], 1)
        worst = torch.zeros(cross.shape[0], dtype=points.dtype)
        for c in (1, 4):
            line = _lines(rows[:, c], rows[:, c + 1], rows[:, c + 2], tris, window, grid)
            d = (line * p).sum(1).abs() / line[:, :2].norm(dim=1)
            worst = torch.maximum(worst, d.nan_to_num(torch.inf))
        out[cross] = worst
    return out


def _row_error(rebuilt: torch.Tensor, engine: torch.Tensor, chunk: int = 1 << 20) -> torch.Tensor:
    """``max |rebuilt - engine|`` per row ``[V]`` (NaN stays NaN), a chunk of rows at a time so
    that no ``[V, 2]`` temporaries are made (tens of millions of vertices on big scenes)."""
    out = torch.empty(rebuilt.shape[0], dtype=rebuilt.dtype)
    for s in range(0, rebuilt.shape[0], chunk):
        torch.amax((rebuilt[s : s + chunk] - engine[s : s + chunk]).abs(), 1, out=out[s : s + chunk])
    return out


def _rebuild_vertices(polys, tris: torch.Tensor, window: torch.Tensor, pixel_size: float) -> torch.Tensor:
    """Polygon vertices rebuilt from provenance on the differentiable triangles.

    A vertex whose provenance names lines the engine's vertex is not on would rebuild to an
    arbitrary point and corrupt its pixel: there the engine's position is used as a
    constant instead (exact image, no gradient through that vertex) and a
    :class:`ProvenanceMismatchWarning` says how many. The same is done, silently, for
    correct but ill-conditioned crossings that rebuild far from the engine's vertex. If a
    replaced row is non-finite (lines that coincide), all rows are rebuilt once more with it
    as a harmless window corner, so that no NaN can leak into the backward pass.
    """
    prov = polys.provenance
    rebuilt = rebuild_vertices(prov, tris, window, grid=polys.grid)
    engine = polys.vertices.to(rebuilt.dtype)
    err = _row_error(rebuilt.detach(), engine)
    suspect = (~(err <= PROVENANCE_TOLERANCE)).nonzero().squeeze(1)  # NaN is suspect too
    if suspect.numel() == 0:
        return rebuilt
    off_line = ~(
        _distance_to_named_lines(prov[suspect], engine[suspect], tris.detach(), window, polys.grid)
        <= PROVENANCE_TOLERANCE
    )
    far = ~(err[suspect] <= PROVENANCE_FAR_FRACTION * pixel_size)
    if bool(off_line.any()):
        warnings.warn(
            f"{int(off_line.sum())} of {err.numel()} polygon vertices do not lie on the lines their "
            f"provenance names (max rebuild error {float(err[suspect][off_line].nan_to_num(torch.inf).max()):.3g}); "
            "using the engine's positions there, without gradient",
            ProvenanceMismatchWarning,
            stacklevel=3,
        )
    bad_rows = suspect[off_line | far]
    if bad_rows.numel() == 0:
        return rebuilt
    bad = torch.zeros(err.shape[0], dtype=torch.bool)
    bad[bad_rows] = True
    wild = rebuilt.detach()[bad_rows]
    if not bool((torch.isfinite(wild) & (wild.abs() < 1e100)).all()):
        # A non-finite crossing (coincident lines) would turn the zero gradient that
        # torch.where sends it into NaN (0/0) upstream: rebuild once more without it.
        prov = prov.clone()
        prov[bad_rows] = torch.tensor([WINDOW_CORNER, 0, -1, -1, -1, -1, -1], dtype=prov.dtype)
        rebuilt = rebuild_vertices(prov, tris, window, grid=polys.grid)
    return torch.where(bad.unsqueeze(1), engine, rebuilt)


def _face_albedo(scene) -> torch.Tensor:
    """float64 ``[F_total, 3]`` colour per global face (differentiable in every parameter).

    What albedo mode shows (``Material.face_base_color``): a Diffuse's albedo, a conductor's
    specular reflectance, a TwoSided's inner material's colour; an area light shows its
    material's colour, black when it has none (it emits only).
    """
    rows = []
    for item in scene.objects():
        if not isinstance(item, TriangleSet):
            continue  # point lights have no geometry
        if item.material is None:
            rows.append(torch.zeros(item.num_faces, 3, dtype=torch.float64))
        else:
            rows.append(item.material.face_base_color(item.num_faces).to(torch.float64))
    return torch.cat(rows)


def _dominant(pixel, gface, area, num_pixels: int, num_faces: int):
    """Per pixel, the global face (or -1) of largest total visible area; ``[num_pixels]``."""
    key = pixel * (num_faces + 1) + (gface + 1)  # background is slot 0 of its pixel
    uniq, inv = torch.unique(key, return_inverse=True)
    total = torch.zeros(uniq.shape[0], dtype=area.dtype).index_add_(0, inv, area)
    gpix = uniq // (num_faces + 1)
    best = torch.full((num_pixels,), -torch.inf, dtype=area.dtype).scatter_reduce(0, gpix, total, "amax")
    winner = total == best[gpix]
    big = torch.iinfo(torch.int64).max
    pick = torch.full((num_pixels,), big, dtype=torch.int64)
    pick = pick.scatter_reduce(0, gpix[winner], uniq[winner], "amin")
    out = pick % (num_faces + 1) - 1
    return torch.where(pick == big, torch.full_like(out, -1), out)


def render(scene, mode: str = "albedo", *, tile: int = 16, aovs: bool = False, split_penetrating: bool = True,
           refine=0.1, progress=False):
    """Render the exact, anti-aliased primary-visibility image of ``scene``.

    Args:
        scene: a ``torchvec.Scene`` (meshes, camera, background).
        mode: ``"albedo"``: each surface shows its material's colour, unlit (a Diffuse's
            albedo, a conductor's specular reflectance, a TwoSided's inner material's colour;
            area lights occlude like any surface and show their material's colour, black
            for an emit-only light).
            ``"direct"``: linear-RGB radiance lit by the scene's area lights, with exact
            soft shadows and analytic shading (``torchvec.direct``; paper §3.2, §5.2).
        tile: beam size in pixels handed to the visibility engine, a power of two (1 = one
            beam per pixel as in the paper); performance only, the image does not depend on it.
        aovs: also return coverage and dominant-face ids (:class:`RenderResult`).
        split_penetrating: resolve triangles that pass through each other exactly, by
            splitting along the line where they meet (beyond the paper, which assumes no
            penetration); False decides each overlap by its centroid's depth.
        refine: ``"direct"`` mode only: which pixels (those whose first shading bends
            most) are shaded again at sub-pixel shading points: a number, the fraction of
            pixels at 128x128 and below (2x2 points per visible piece, 4x4 for the most
            curved tenth of them; larger images refine a share falling as 1/side, since
            those pixels lie along curves), or a :class:`torchvec.Refinement` for the grids
            too (``torchvec.HIGH_QUALITY`` for reference images); 0 gives one shading point
            per group of pieces everywhere. The default 0.1 cut the error of the benchmark
            cow scene 10x for ~25-40% more time (tables in :class:`torchvec.Refinement`).
        progress: ``True`` shows a progress bar per stage on stderr (a 512x512 direct
            render takes ~20 s on two cores); a callable ``progress(stage, done, total)``
            receives the same counts (``torchvec.progress`` names the stages); ``False``
            reports nothing.

    Returns:
        ``[H, W, 3]`` image (float32, or float64 if any scene input is float64), or a
        :class:`RenderResult` when ``aovs`` is True. Gradients reach every mesh's vertices,
        the camera's origin/target/up/fov, the albedo and the background; in ``"direct"``
        mode also the area lights' vertices and radiance and every material parameter
        (albedo, alpha, specular reflectance), through shadows and shading alike.

    Raises:
        TypeError: ``scene`` is not a Scene, or ``progress`` is neither a bool nor a callable.
        ValueError: unknown ``mode``, bad ``tile`` or ``refine``, or any invalid scene input (named);
            ``aovs=True`` with ``mode="direct"``.
        NotImplementedError: ``mode="direct"`` with a ``PointLight`` or a perfect-mirror
            ``Conductor`` (named).

    Example:
        >>> import torchvec
        >>> cam = torchvec.Camera.look_at(torch.tensor([0., 0., 3.]), torch.zeros(3),
        ...                               torch.tensor([0., 1., 0.]), fov=60.0, width=4, height=4)
        >>> quad = torchvec.Mesh(torch.tensor([[-5., -5, 0], [5, -5, 0], [5, 5, 0], [-5, 5, 0]]),
        ...                      torch.tensor([[0, 1, 2], [0, 2, 3]]), torchvec.Diffuse([1., 0., 0.]))
        >>> torchvec.render(torchvec.Scene([quad], camera=cam))[0, 0].tolist()
        [1.0, 0.0, 0.0]
    """
    if not isinstance(scene, Scene):
        raise TypeError(f"scene must be a torchvec.Scene, got {type(scene).__name__}")
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if isinstance(tile, bool) or not isinstance(tile, int) or tile <= 0:
        raise ValueError(f"tile must be a positive int, got {tile!r}")
    if not isinstance(refine, Refinement):
        if isinstance(refine, bool) or not isinstance(refine, (int, float)) or not 0.0 <= float(refine) <= 1.0:
            raise ValueError(f"refine must be a number in [0, 1] or a torchvec.Refinement, got {refine!r}")
        refine = Refinement(fraction=float(refine))
    with _progress.reporting(progress):  # checks `progress` first
        scene.validate()
        return _render_validated(scene, mode, tile, aovs, split_penetrating, refine)


def _render_validated(scene, mode, tile, aovs, split_penetrating, refine):
    """:func:`render` after its checks."""
    out_dtype = scene.float_dtype()
    if mode == "direct":
        if aovs:
            raise ValueError("aovs=True is only available with mode='albedo'")
        # Imported here: torchvec.direct reuses this module's vertex rebuild.
        from .direct import render_direct

        image = render_direct(scene, tile=tile, split_penetrating=split_penetrating, refine=refine)
        return image.reshape(scene.camera.height, scene.camera.width, 3).to(out_dtype)
    cam = scene.camera
    width, height = cam.width, cam.height
    num_pixels = width * height
    num_faces = scene.num_faces
    background = scene.background.to(torch.float64)

    proj: ProjectedTriangles = project_scene(scene)
    tris = proj.triangles
    if len(proj) == 0:
        # Nothing in view: background only (still differentiable in the background colour).
        color = torch.zeros(num_pixels, 3, dtype=torch.float64)
        cover = torch.zeros(num_pixels, dtype=torch.float64)
        all_pixel = all_gface = torch.zeros(0, dtype=torch.int64)
        all_area = torch.zeros(0, dtype=torch.float64)
    else:
        # Topology from the engine on detached input; geometry rebuilt differentiably.
        _progress.begin("visibility", 1)
        polys = pixel_polygons(tris.detach(), width, height, tile=tile, split_penetrating=split_penetrating)
        _progress.advance(1)
        window = torch.tensor(_IMAGE_WINDOW, dtype=torch.float64)
        verts = _rebuild_vertices(polys, tris, window, min(2.0 / width, 2.0 / height))
        # Paper Eq. 7: Area(p_k), normalised by the pixel area (box filter = mean).
        pixel_area = (2.0 / width) * (2.0 / height)
        weight = polygon_areas(verts, polys.offsets) / pixel_area
        fg = polys.triangle >= 0
        pixel = polys.pixel[fg]
        gface = proj.global_face[polys.triangle[fg]]
        fg_area = weight[fg]
        albedo = _face_albedo(scene)[gface]
        color = torch.zeros(num_pixels, 3, dtype=torch.float64).index_add(0, pixel, fg_area.unsqueeze(1) * albedo)
        cover = torch.zeros(num_pixels, dtype=torch.float64).index_add(0, pixel, fg_area)
        all_pixel = polys.pixel
        all_gface = torch.where(fg, proj.global_face[polys.triangle.clamp_min(0)], torch.full_like(polys.pixel, -1))
        all_area = weight.detach()

    # The visible polygons tile each pixel, so the background's share is 1 - coverage.
    image = color + (1.0 - cover).unsqueeze(1) * background
    image = image.reshape(height, width, 3).to(out_dtype)
    if not aovs:
        return image

    coverage = cover.reshape(height, width).to(out_dtype)
    if all_pixel.numel():
        tid = _dominant(all_pixel, all_gface, all_area, num_pixels, num_faces)
    else:
        tid = torch.full((num_pixels,), -1, dtype=torch.int64)
    offsets = scene.face_offsets()
    mesh_id = torch.searchsorted(offsets, tid.clamp_min(0), right=True) - 1
    face_id = tid - offsets[mesh_id]
    bg = tid < 0
    mesh_id = torch.where(bg, -1, mesh_id)
    face_id = torch.where(bg, -1, face_id)
    shape = (height, width)
    return RenderResult(image, coverage, mesh_id.reshape(shape), face_id.reshape(shape), tid.reshape(shape))


class Renderer(torch.nn.Module):
    """``torch.nn.Module`` wrapper of :func:`render` for training loops.

    Args:
        mode: see :func:`render`.
        tile: see :func:`render`.
        aovs: see :func:`render`.
        split_penetrating: see :func:`render`.
        refine: see :func:`render` (``"direct"`` mode).

    Example:
        In a training loop, ``image = Renderer()(scene)`` then ``loss(image).backward()``.
    """

    def __init__(self, mode: str = "albedo", *, tile: int = 16, aovs: bool = False, split_penetrating: bool = True,
                 refine=0.1):
        super().__init__()
        if mode not in MODES:
            raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
        self.mode, self.tile, self.aovs, self.split_penetrating = mode, tile, aovs, split_penetrating
        self.refine = refine

    def forward(self, scene):
        """Render ``scene``; returns what :func:`render` returns."""
        return render(scene, self.mode, tile=self.tile, aovs=self.aovs, split_penetrating=self.split_penetrating,
                      refine=self.refine)

    def extra_repr(self) -> str:
        return (f"mode={self.mode!r}, tile={self.tile}, aovs={self.aovs}, split_penetrating={self.split_penetrating}, "
                f"refine={self.refine!r}")
