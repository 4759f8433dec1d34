"""Public names of the primary-visibility renderer, for ``torchvec/__init__.py`` to re-export.

``from .api_render import *`` exposes the scene model, camera, mesh loading, projection
and ``render``/``Renderer`` (issue 3), materials, lights and the Mitsuba scene loader (issue 4).
"""

from .camera import Camera
from .lights import AreaLight, PointLight
from .materials import Conductor, Diffuse, Material, RoughConductor, TwoSided
from .mesh_io import load_mesh
from .mitsuba_xml import load_mitsuba
from .projection import ProjectedTriangles, project_scene
from .render import ProvenanceMismatchWarning, Renderer, RenderResult, render
from .scene import Mesh, Scene, SceneGeometry
from .subpixel import HIGH_QUALITY, Refinement

__all__ = [
    "AreaLight",
    "Camera",
    "Conductor",
    "Diffuse",
    "HIGH_QUALITY",
    "Material",
    "Mesh",
    "PointLight",
    "ProjectedTriangles",
    "ProvenanceMismatchWarning",
    "Refinement",
    "RenderResult",
    "Renderer",
    "RoughConductor",
    "Scene",
    "SceneGeometry",
    "TwoSided",
    "load_mesh",
    "load_mitsuba",
    "project_scene",
    "render",
]
