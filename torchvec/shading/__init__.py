"""Analytic shading integrals over spherical polygons: Lambertian (paper Eq. 10) and GGX
via Linearly Transformed Cosines (paper Eqs. 14-16).

Pure PyTorch; nothing here imports the C++ engine (``torchvec._C``), so this subpackage
works, and is tested, on its own.
"""

from . import ggx_reference
from .ltc import (
    ggx_specular_integral,
    load_ltc_table,
    ltc_fresnel,
    ltc_integral,
    ltc_magnitude,
    ltc_matrix,
    roughness_from_alpha,
    shading_frame,
)
from .polygon_irradiance import clip_polygon_to_horizon, polygon_irradiance, vector_irradiance

__all__ = [
    "clip_polygon_to_horizon",
    "polygon_irradiance",
    "vector_irradiance",
    "ltc_matrix",
    "ltc_magnitude",
    "ltc_fresnel",
    "ltc_integral",
    "ggx_specular_integral",
    "shading_frame",
    "load_ltc_table",
    "roughness_from_alpha",
    "ggx_reference",
]
