"""Same XML file, same image: ``render(mode="direct")`` against Mitsuba 3's ``direct`` integrator.

Both renderers read one Mitsuba scene file (torchvec through ``torchvec.load_mitsuba``): a
diffuse ground, a box casting a soft shadow and a downward-facing rectangle light, seen
through a ``box`` pixel filter. Mitsuba's estimate is unbiased, so with two independent
seeds ``a`` and ``b`` its per-pixel noise is measured by ``a - b`` and our image must sit
within that noise of ``(a + b) / 2`` (for diffuse surfaces the only approximation on our
side is one shading point per face and pixel). For a GGX box the difference is the LTC
fit's error, which is reported, not bounded tightly. Needs the optional ``mitsuba``
package; marked slow.
"""

import math
import os
from pathlib import Path

import numpy as np
import pytest

_LLVM = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"
if "DRJIT_LIBLLVM_PATH" not in os.environ and Path(_LLVM).exists():
    os.environ["DRJIT_LIBLLVM_PATH"] = _LLVM  # the fast llvm variant needs LLVM >= 16

mi = pytest.importorskip("mitsuba")

import torchvec  # noqa: E402

W, H, SPP = 48, 36, 2048

XML = """<scene version="3.0.0">
    <sensor type="perspective">
        <float name="fov" value="50"/>
        <transform name="to_world">
            <lookat origin="0.9, 2.1, 3.2" target="0.1, 0.15, 0.0" up="0, 1, 0"/>
        </transform>
        <film type="hdrfilm">
            <integer name="width" value="{w}"/>
            <integer name="height" value="{h}"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <bsdf type="diffuse" id="grey">
        <rgb name="reflectance" value="0.7, 0.7, 0.7"/>
    </bsdf>
    <shape type="rectangle" id="ground">
        <transform name="to_world">
            <rotate x="1" angle="-90"/>
            <scale value="3"/>
        </transform>
        <ref id="grey"/>
    </shape>
    <shape type="cube" id="box">
        <transform name="to_world">
            <scale value="0.35"/>
            <rotate y="1" angle="25"/>
            <translate value="0, 0.35, 0"/>
        </transform>
        {box_bsdf}
    </shape>
    <shape type="rectangle" id="light">
        <transform name="to_world">
            <rotate x="1" angle="90"/>
            <scale value="0.45"/>
            <translate value="0.6, 1.7, 0.4"/>
        </transform>
        <emitter type="area">
            <rgb name="radiance" value="6, 5, 4"/>
        </emitter>
    </shape>
</scene>
"""

DIFFUSE_BOX = '<bsdf type="diffuse"><rgb name="reflectance" value="0.8, 0.35, 0.2"/></bsdf>'
GGX_BOX = (
    '<bsdf type="roughconductor"><string name="distribution" value="ggx"/><float name="alpha" value="0.3"/>'
    '<string name="material" value="none"/><rgb name="specular_reflectance" value="0.9, 0.8, 0.7"/></bsdf>'
)


def _set_variant():
    for variant in ("llvm_ad_rgb", "scalar_rgb"):
        try:
            mi.set_variant(variant)
            return variant
        except Exception:  # a variant can be missing or refuse the installed LLVM
            continue
    pytest.skip("no usable Mitsuba variant")


def _render_both(tmp_path, box_bsdf):
    path = tmp_path / "scene.xml"
    path.write_text(XML.format(w=W, h=H, box_bsdf=box_bsdf))
    _set_variant()
    scene = mi.load_file(str(path))
    integrator = mi.load_dict({"type": "direct"})
    a = np.array(mi.render(scene, integrator=integrator, spp=SPP, seed=1))[..., :3]
    b = np.array(mi.render(scene, integrator=integrator, spp=SPP, seed=2))[..., :3]
    ours = torchvec.render(torchvec.load_mitsuba(str(path)), mode="direct").detach().numpy()
    return ours, a, b


@pytest.mark.slow
def test_diffuse_scene_matches_mitsuba_direct_within_its_noise(tmp_path):
    ours, a, b = _render_both(tmp_path, DIFFUSE_BOX)
    mean = 0.5 * (a + b)
    noise = np.sqrt(np.mean((a - b) ** 2)) / 2  # rms noise of the mean of the two renders
    err = ours - mean
    rms = np.sqrt(np.mean(err ** 2))
    print(f"mitsuba direct, {SPP} spp x 2: rms noise of the mean {noise:.3g}, rms(ours - mean) {rms:.3g}, "
          f"bias {err.mean():.3g}, image mean {mean.mean():.3g}")
    # Measured: rms 7.7e-4 against a noise of 6.3e-4 (1.23x). The excess, sqrt(7.7^2 -
    # 6.3^2) = 4.5e-4, sits in a few pixels at the box's contact shadow, where one shading
    # point per visible piece cannot follow a penumbra that changes within the pixel.
    assert rms < 1.35 * noise, (rms, noise)
    # No systematic offset: measured 5e-5, 0.05% of the image mean.
    assert abs(err.mean()) < 3 * noise / math.sqrt(err.size) + 1e-3 * mean.mean(), err.mean()
    assert mean.max() > 0.5  # the light and lit ground are there: not a black-image match


@pytest.mark.slow
def test_ggx_box_reports_ltc_error(tmp_path):
    ours, a, b = _render_both(tmp_path, GGX_BOX)
    mean = 0.5 * (a + b)
    noise = np.sqrt(np.mean((a - b) ** 2)) / 2
    rms = np.sqrt(np.mean((ours - mean) ** 2))
    print(f"GGX alpha 0.3: rms noise {noise:.3g}, rms(ours - mitsuba) {rms:.3g} (LTC fit error), "
          f"relative to the image rms {rms / np.sqrt(np.mean(mean ** 2)):.3g}")
    # The LTC table's error dominates (torchvec.shading.ltc: up to 7% of the albedo at 60
    # degrees, 18% at 80; the box's sides are seen at grazing angles): measured 6.3% of the
    # image rms. A wrong frame, sign or roughness mapping gives tens of %.
    assert rms < 0.1 * np.sqrt(np.mean(mean ** 2)) + 2 * noise
