"""Builds torchvec's C++ CPU extension ahead of time (torch.utils.cpp_extension).

Build with ``pip install --no-build-isolation -e .`` so the installed torch is used
(an isolated build would download another torch). ``DEBUG=1`` gives ``-O0 -g`` with
AddressSanitizer and UBSan for hunting memory errors in the geometry core.
``TORCHVEC_NINJA=1`` builds with ninja (incremental, ``MAX_JOBS`` in parallel) where it is
installed: for development; the default needs nothing beyond a compiler.
"""

import glob
import os

from setuptools import find_packages, setup
from torch.utils.cpp_extension import BuildExtension, CppExtension

debug = os.environ.get("DEBUG", "0") == "1"
use_ninja = os.environ.get("TORCHVEC_NINJA", "0") == "1"
sources = sorted(glob.glob("csrc/core/*.cpp")) + sorted(glob.glob("csrc/torch/*.cpp"))
cxx_flags = ["-std=c++17", "-fopenmp", "-DTORCHVEC_WITH_OPENMP"]
link_flags = ["-fopenmp"]
if debug:
    cxx_flags += ["-O0", "-g", "-fsanitize=address,undefined", "-fno-omit-frame-pointer"]
    link_flags += ["-fsanitize=address,undefined"]
else:
    # Hidden visibility: nothing outside this library calls its C++ functions (Python reaches
    # them through the module's init and torch's op registry). Exported, every call from one
    # engine function to another went through the PLT and could not be inlined, as another
    # library might interpose it: 378 such call sites (bounds, make_convex, Vbvh::attach...).
    # Hidden, the dragon's vectorize runs 3.0% fewer instructions, output bitwise the same.
    cxx_flags += ["-O3", "-DNDEBUG", "-fvisibility=hidden", "-fvisibility-inlines-hidden"]

setup(
    name="torchvec",
    version="0.1.0",
    description="Vectorization: fast, analytic and differentiable visibility for PyTorch",
    packages=find_packages(include=["torchvec", "torchvec.*"]),
    package_data={"torchvec": ["data/*", "data/ltc/*", "data/meshes/*"]},
    ext_modules=[
        CppExtension(
            "torchvec._C",
            sources,
            include_dirs=[os.path.abspath("csrc")],
            extra_compile_args={"cxx": cxx_flags},
            extra_link_args=link_flags,
        )
    ],
    cmdclass={"build_ext": BuildExtension.with_options(use_ninja=use_ninja)},
    python_requires=">=3.10",
    install_requires=["torch>=2.4", "numpy", "trimesh", "scikit-image", "tqdm"],
    extras_require={"test": ["pytest", "shapely"], "validation": ["mitsuba"]},
)
