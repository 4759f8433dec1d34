"""torchvec: rendering by vectorization (Zhou et al., ACM TOG 2021) for PyTorch.

Beam tracing with exact, order-independent 2D hidden-surface removal, so that pixel
coverage and visibility are computed analytically and their gradients are exact.
"""

from . import provenance
from .api_render import *  # noqa: F401,F403  (scene model, camera, render, Renderer)
from .api_render import __all__ as _render_all
from .integrals import polygon_areas
from .pixel_beams import PixelPolygons, pixel_polygons
from .rebuild import rebuild_vertices
from .scene_bvh import FrustumHits, SceneBVH, frustum_query
from .vectorize import FIXED_POINT_SCALE, VisiblePolygons, vectorize

__all__ = [
    "vectorize",
    "VisiblePolygons",
    "pixel_polygons",
    "PixelPolygons",
    "SceneBVH",
    "FrustumHits",
    "frustum_query",
    "polygon_areas",
    "rebuild_vertices",
    "provenance",
    "FIXED_POINT_SCALE",
    *_render_all,
]
