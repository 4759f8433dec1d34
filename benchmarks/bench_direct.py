"""Benchmark of direct lighting (issue 4; paper §5.2, Table 1 "Cow", Fig. 8).

Scene: Spot the cow (``torchvec/data/meshes/spot.obj``, 5856 triangles; ``--subdivide 1``
splits every triangle into 4 for 23k, the paper's cow size), diffuse, on a diffuse ground
plane, lit by 3 rectangle area lights, seen at ``--size`` x ``--size`` (512 default). The
scene is written once as a Mitsuba 3 XML file and both renderers read that file
(``torchvec.load_mitsuba`` and ``mitsuba.load_file``).

Measured, each thread count in its own subprocess (so that ``OMP_NUM_THREADS`` applies):

    forward   ``render(mode="direct")`` under ``torch.no_grad``
    fwd+bwd   the same with every mesh and light vertex requiring grad, then ``backward``
              of a random-weighted sum of the image (one pass: all vertex gradients)

then, against a ``--ref-spp`` (4096) Mitsuba ``direct`` reference:

    equal time  Mitsuba ``direct`` with the spp that takes as long as our 2-thread forward
                (from a timed calibration render), capped at a quarter of the reference's
                spp (beyond, the comparison would measure the reference's noise, which is
                recorded too, from its two independent halves); RMSE of both to the reference.
    gradients   d(image)/d(height of light 0): ours (one forward-mode jvp) and Mitsuba's
                ``direct_projective`` (forward mode) at the spp taking as long as our jvp;
                RMSE of both to central finite differences of our own renders (step
                ``--fd-step``; our image is deterministic, so the FD is noise-free).

and, with ``--supersample K`` (4 by default), our own render at K times the size,
box-filtered (with ``--ref-refine``, by default ``Refinement(0.3, 2, 1/3, 8)``): a
reference for our error far below Mitsuba's reference noise, against which Mitsuba's
uncapped equal-time render is compared too. ``--refine high`` times and compares our
``torchvec.HIGH_QUALITY`` setting instead of render's default (both are quality knobs, as
Mitsuba's spp is: equal time is what makes them comparable).

Paper anchor: Cow (23k triangles, 3 lights) 2.1 s forward, 3.8 s with AD on 16 threads of
an i9-9900K; issue target: within 2x of that on this 2-core machine, and >= 10x lower RMSE
than Mitsuba at equal time. Results: ``benchmarks/results/direct.json`` and ``direct.png``
(ours | Mitsuba equal time | reference, and the two derivative images).

    python benchmarks/bench_direct.py                     # full run (several minutes)
    python benchmarks/bench_direct.py --size 128 --ref-spp 1024 --subdivide 0   # quick
    python benchmarks/bench_direct.py --size 128 --threads 2 --no-gradients --refine high   # equal-time RMSE
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SPOT = ROOT / "torchvec" / "data" / "meshes" / "spot.obj"
RESULTS = HERE / "results" / "direct.json"
PNG = HERE / "results" / "direct.png"
LLVM = "/usr/lib/x86_64-linux-gnu/libLLVM.so.19.1"

PAPER = {"scene": "Cow", "triangles": 23_000, "lights": 3, "forward_s": 2.1, "ad_s": 3.8, "threads": 16, "cores": 8}

# (translate x y z, half size, radiance): downward-facing squares (rectangles rotated +90 about x).
LIGHTS = [((-1.2, 2.4, -1.0), 0.45, (7.0, 6.5, 6.0)), ((1.6, 1.9, -0.4), 0.3, (5.0, 3.0, 1.5)), ((0.2, 2.8, 1.5), 0.4, (1.5, 3.0, 6.0))]

XML = """<scene version="3.0.0">
    <sensor type="perspective">
        <float name="fov" value="40"/>
        <transform name="to_world"><lookat origin="2.2, 1.3, -2.7" target="0, 0.1, 0.0" up="0, 1, 0"/></transform>
        <film type="hdrfilm">
            <integer name="width" value="{size}"/><integer name="height" value="{size}"/>
            <rfilter type="box"/>
        </film>
    </sensor>
    <shape type="obj" id="cow">
        <string name="filename" value="{cow}"/>
        <boolean name="face_normals" value="true"/>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.75, 0.55, 0.4"/></bsdf>
    </shape>
    <shape type="rectangle" id="ground">
        <transform name="to_world"><rotate x="1" angle="-90"/><scale value="4"/><translate value="0, {floor}, 0"/></transform>
        <bsdf type="diffuse"><rgb name="reflectance" value="0.6, 0.6, 0.6"/></bsdf>
    </shape>
{lights}</scene>
"""

LIGHT_XML = """    <shape type="rectangle" id="light{i}">
        <transform name="to_world"><rotate x="1" angle="90"/><scale value="{half}"/><translate value="{x}, {y}, {z}"/></transform>
        <emitter type="area"><rgb name="radiance" value="{r}, {g}, {b}"/></emitter>
    </shape>
"""


def write_scene(folder: Path, size: int, subdivide: int) -> tuple[Path, int]:
    """The cow OBJ (optionally subdivided) and the XML; returns (xml path, cow triangles)."""
    import trimesh

    cow = trimesh.load(SPOT, process=False, force="mesh")
    for _ in range(subdivide):
        cow = cow.subdivide()
    cow_path = folder / "cow.obj"
    cow.export(cow_path)
    lights = "".join(
        LIGHT_XML.format(i=i, half=h, x=c[0], y=c[1], z=c[2], r=r[0], g=r[1], b=r[2]) for i, (c, h, r) in enumerate(LIGHTS)
    )
    xml = XML.format(size=size, cow=cow_path, floor=float(cow.vertices[:, 1].min()), lights=lights)
    path = folder / "scene.xml"
    path.write_text(xml)
    return path, len(cow.faces)


# --- workers (subprocesses) ---------------------------------------------------------------


def refinement(name: str):
    """The ``refine`` argument of render for a ``--refine`` / ``--ref-refine`` name."""
    import torchvec

    # The reference refines 30% of the pixels at any size (reference_side=None), as it did
    # before the default share fell with the image side: its error stays far below ours.
    return {"default": torchvec.Refinement(), "high": torchvec.HIGH_QUALITY,
            "reference": torchvec.Refinement(0.3, 2, 1.0 / 3.0, 8, reference_side=None)}[name]


def worker_torchvec(xml: str, threads: int, out: str, fd_step: float, derivatives: bool, forward_only: bool = False,
                    refine: str = "default") -> dict:
    import torch

    import torchvec

    torch.set_num_threads(threads)
    setting = refinement(refine)
    scene = torchvec.load_mitsuba(xml)
    objects = list(scene.meshes) + list(scene.lights)
    for o in objects:
        o.vertices = o.vertices.detach().to(torch.float64)
    result = {"threads": threads, "triangles": sum(o.num_faces for o in objects)}

    t0 = time.perf_counter()
    with torch.no_grad():
        image = torchvec.render(scene, mode="direct", refine=setting)
    result["forward_s"] = time.perf_counter() - t0
    if forward_only:
        np.savez(out, image=image.numpy())
        return result

    leaves = [o.vertices.clone().requires_grad_() for o in objects]
    for o, v in zip(objects, leaves):
        o.vertices = v
    w = torch.rand(image.shape, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    t0 = time.perf_counter()
    img = torchvec.render(scene, mode="direct", refine=setting)
    (img * w).sum().backward()
    result["forward_backward_s"] = time.perf_counter() - t0
    result["grad_finite"] = bool(all(torch.isfinite(v.grad).all() for v in leaves))
    for o, v in zip(objects, leaves):
        o.vertices = v.detach()
    arrays = {"image": image.numpy()}

    if derivatives:
        light = scene.lights[0]
        v0 = light.vertices.clone()
        up = torch.tensor([0.0, 1.0, 0.0], dtype=torch.float64)

        def image_at(s):
            light.vertices = v0 + s * up
            return torchvec.render(scene, mode="direct", refine=setting)

        t0 = time.perf_counter()
        _, d = torch.autograd.functional.jvp(image_at, (torch.zeros((), dtype=torch.float64),), (torch.ones((), dtype=torch.float64),))
        result["jvp_s"] = time.perf_counter() - t0
        with torch.no_grad():
            hi = image_at(torch.tensor(fd_step, dtype=torch.float64))
            lo = image_at(torch.tensor(-fd_step, dtype=torch.float64))
        arrays["d_ours"] = d.numpy()
        arrays["d_fd"] = ((hi - lo) / (2 * fd_step)).numpy()
    np.savez(out, **arrays)
    return result


def worker_mitsuba(xml: str, out: str, ref_spp: int, seconds: float, jvp_seconds: float | None) -> dict:
    os.environ.setdefault("DRJIT_LIBLLVM_PATH", LLVM)
    import drjit as dr
    import mitsuba as mi

    variant = "llvm_ad_rgb"
    try:
        mi.set_variant(variant)
    except Exception:  # no usable LLVM: the slower scalar variant (no projective gradients)
        variant = "scalar_rgb"
        mi.set_variant(variant)
    scene = mi.load_file(xml)
    direct = mi.load_dict({"type": "direct"})
    result = {"variant": variant}

    def render(spp, seed, integrator=direct):
        img = mi.render(scene, integrator=integrator, spp=spp, seed=seed)
        return np.array(img)[..., :3]

    # Reference in chunks (bounded memory), kept as two independent halves whose difference
    # measures the reference's own noise; then a calibration of the time per sample.
    chunk = min(ref_spp // 2, 256)
    n_chunks = max(2, ref_spp // chunk)
    t0 = time.perf_counter()
    parts = [render(chunk, 1000 + k) for k in range(n_chunks)]
    half_a, half_b = sum(parts[0::2]) / len(parts[0::2]), sum(parts[1::2]) / len(parts[1::2])
    ref = sum(parts) / n_chunks
    result["reference_spp"] = chunk * n_chunks
    result["reference_s"] = time.perf_counter() - t0
    result["reference_noise_rms"] = float(np.sqrt(np.mean((half_a - half_b) ** 2)) / 2)
    render(4, 7)  # warm-up (JIT compilation)
    t0 = time.perf_counter()
    render(16, 8)
    per_spp = (time.perf_counter() - t0) / 16
    spp = max(1, int(round(seconds / per_spp)))
    # An equal-time render with as many samples as the reference would be compared with
    # the reference's noise: cap it at a quarter of the reference's samples.
    capped = spp > result["reference_spp"] // 4
    spp = min(spp, result["reference_spp"] // 4)
    t0 = time.perf_counter()
    eq = render(spp, 9)
    result["equal_time"] = {"spp": spp, "seconds": time.perf_counter() - t0, "target_seconds": seconds,
                            "capped_at_quarter_of_reference": capped}
    arrays = {"reference": ref, "equal_time": eq}
    if capped:
        # Uncapped, for the comparison against our supersampled image (not Mitsuba's noise).
        full = max(1, int(round(seconds / per_spp)))
        t0 = time.perf_counter()
        arrays["equal_time_uncapped"] = render(full, 10)
        result["equal_time_uncapped"] = {"spp": full, "seconds": time.perf_counter() - t0}

    if jvp_seconds is not None and variant.startswith("llvm"):
        projective = mi.load_dict({"type": "direct_projective"})
        params = mi.traverse(scene)
        key = "light0.to_world"  # a rectangle shape exposes its transform, not its vertices
        t0_world = mi.Transform4f(params[key])

        def d_render(spp, seed):
            h = mi.Float(0.0)
            dr.enable_grad(h)
            params[key] = mi.Transform4f().translate(mi.Vector3f(0.0, h, 0.0)) @ t0_world
            params.update()
            img = mi.render(scene, params, integrator=projective, spp=spp, seed=seed)
            dr.forward(h)
            return np.array(dr.grad(img))[..., :3]

        d_render(4, 11)  # warm-up
        t0 = time.perf_counter()
        d_render(4, 12)
        per_spp = (time.perf_counter() - t0) / 4
        dspp = max(1, int(round(jvp_seconds / per_spp)))
        t0 = time.perf_counter()
        arrays["d_mitsuba"] = d_render(dspp, 13)
        result["gradient_equal_time"] = {"spp": dspp, "seconds": time.perf_counter() - t0, "target_seconds": jvp_seconds}
    np.savez(out, **arrays)
    return result


_MARK = "BENCH_RESULT "

# --- driver -------------------------------------------------------------------------------


def _run(args_list: list[str], env_threads: int | None = None) -> dict:
    env = dict(os.environ)
    if env_threads is not None:
        env["OMP_NUM_THREADS"] = str(env_threads)
    proc = subprocess.run([sys.executable, __file__, *args_list], env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"worker {args_list[:2]} failed:\n{proc.stderr[-3000:]}")
    # Mitsuba logs warnings to stdout: the result is the line with the marker.
    line = next(x for x in reversed(proc.stdout.splitlines()) if _MARK in x)  # (after colour codes)
    return json.loads(line.split(_MARK, 1)[1])


def _rmse(a, b) -> float:
    return float(np.sqrt(np.mean((np.asarray(a) - np.asarray(b)) ** 2)))


def _save_png(ours, eq, ref, d_ours, d_mi, path: Path) -> None:
    from skimage.io import imsave

    def srgb(x):
        c = np.clip(x, 0, 1)
        return np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)

    def diverging(d, vmax):
        x = np.clip(d / vmax, -1, 1)[..., None] if vmax > 0 else np.zeros(d.shape + (1,))
        blue, red, white = np.array([0.230, 0.299, 0.754]), np.array([0.706, 0.016, 0.150]), np.ones(3)
        return srgb(np.where(x < 0, white + (-x) * (blue - white), white + x * (red - white)))

    top = [srgb(ours), srgb(eq), srgb(ref)]
    rows = [np.concatenate(top, 1)]
    if d_ours is not None:
        vmax = float(np.percentile(np.abs(d_ours.sum(-1)), 99.5)) or 1.0
        bottom = [diverging(d_ours.sum(-1), vmax)]
        bottom.append(diverging(d_mi.sum(-1), vmax) if d_mi is not None else np.ones_like(top[0]))
        bottom.append(np.ones_like(top[0]))
        rows.append(np.concatenate(bottom, 1))
    imsave(path, np.round(np.concatenate(rows, 0) * 255).astype(np.uint8), check_contrast=False)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--size", type=int, default=512, help="image width = height in pixels")
    p.add_argument("--subdivide", type=int, default=1, help="midpoint subdivisions of the cow (1: 23k triangles)")
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="thread counts (one subprocess each)")
    p.add_argument("--ref-spp", type=int, default=4096, help="samples per pixel of the Mitsuba reference")
    p.add_argument("--fd-step", type=float, default=1e-3, help="central-difference step of the light height")
    p.add_argument("--no-mitsuba", action="store_true", help="time torchvec only")
    p.add_argument("--no-gradients", action="store_true", help="skip the derivative-image comparison")
    p.add_argument("--supersample", type=int, default=4,
                   help="also render ours at this many times the size and box-filter it: the reference for our "
                        "error, far below Mitsuba's reference noise (0 = skip)")
    p.add_argument("--refine", choices=("default", "high", "reference"), default="default",
                   help="our sub-pixel refinement: render's default, torchvec.HIGH_QUALITY, or the reference's")
    p.add_argument("--ref-refine", choices=("default", "high", "reference"), default="reference",
                   help="refinement of the supersampled reference (reference: Refinement(0.3, 2, 1/3, 8))")
    p.add_argument("--json", default=str(RESULTS), help="results file")
    p.add_argument("--png", default=str(PNG), help="comparison image")
    p.add_argument("--worker", choices=("torchvec", "mitsuba"), help=argparse.SUPPRESS)
    p.add_argument("--xml", help=argparse.SUPPRESS)
    p.add_argument("--out", help=argparse.SUPPRESS)
    p.add_argument("--seconds", type=float, help=argparse.SUPPRESS)
    p.add_argument("--jvp-seconds", type=float, help=argparse.SUPPRESS)
    p.add_argument("--derivatives", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--forward-only", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)

    if args.worker == "torchvec":
        print(_MARK + json.dumps(worker_torchvec(args.xml, args.threads[0], args.out, args.fd_step, args.derivatives,
                                                 args.forward_only, args.refine)))
        return
    if args.worker == "mitsuba":
        print(_MARK + json.dumps(worker_mitsuba(args.xml, args.out, args.ref_spp, args.seconds, args.jvp_seconds)))
        return

    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        xml, cow_tris = write_scene(tmp, args.size, args.subdivide)
        print(f"scene: cow {cow_tris} triangles + ground + {len(LIGHTS)} lights, {args.size}x{args.size}", flush=True)
        cases = []
        best = max(args.threads)
        for n in args.threads:
            want_d = n == best and not args.no_gradients
            extra = ["--derivatives"] if want_d else []
            r = _run(["--worker", "torchvec", "--xml", str(xml), "--threads", str(n), "--out", str(tmp / f"tv{n}.npz"),
                      "--fd-step", str(args.fd_step), "--refine", args.refine, *extra], env_threads=n)
            cases.append(r)
            print(f"torchvec {n} thread(s): forward {r['forward_s']:.2f} s, forward+backward {r['forward_backward_s']:.2f} s"
                  + (f", jvp {r['jvp_s']:.2f} s" if "jvp_s" in r else ""), flush=True)
        ours = np.load(tmp / f"tv{best}.npz")
        fwd_best = next(c for c in cases if c["threads"] == best)
        fine = None
        if args.supersample > 1:
            k = args.supersample
            big = tmp / "big"
            big.mkdir()
            xml_big, _ = write_scene(big, args.size * k, args.subdivide)
            r = _run(["--worker", "torchvec", "--xml", str(xml_big), "--threads", str(best), "--out", str(tmp / "big.npz"),
                      "--forward-only", "--refine", args.ref_refine], env_threads=best)
            img = np.load(tmp / "big.npz")["image"]
            fine = img.reshape(args.size, k, args.size, k, 3).mean((1, 3))
            print(f"torchvec at {k}x the size ({args.size * k}^2), box-filtered: {r['forward_s']:.1f} s", flush=True)

        summary = {
            "target_forward_s": 2 * PAPER["forward_s"],
            "target_ad_s": 2 * PAPER["ad_s"],
            "forward_s": fwd_best["forward_s"],
            "forward_backward_s": fwd_best["forward_backward_s"],
            "forward_within_target": fwd_best["forward_s"] <= 2 * PAPER["forward_s"],
            "ad_within_target": fwd_best["forward_backward_s"] <= 2 * PAPER["ad_s"],
        }
        mitsuba = None
        if not args.no_mitsuba:
            jvp_s = fwd_best.get("jvp_s")
            extra = ["--jvp-seconds", str(jvp_s)] if jvp_s is not None else []
            print(f"mitsuba: {args.ref_spp}-spp reference, equal-time renders ...", flush=True)
            mitsuba = _run(["--worker", "mitsuba", "--xml", str(xml), "--out", str(tmp / "mi.npz"), "--ref-spp", str(args.ref_spp),
                            "--seconds", str(fwd_best["forward_s"]), *extra])
            mi_arrays = np.load(tmp / "mi.npz")
            ref = mi_arrays["reference"]
            summary["rmse_ours_vs_reference"] = _rmse(ours["image"], ref)
            summary["rmse_mitsuba_equal_time_vs_reference"] = _rmse(mi_arrays["equal_time"], ref)
            summary["reference_noise_estimate"] = mitsuba["reference_noise_rms"]
            summary["rmse_ratio_mitsuba_over_ours"] = summary["rmse_mitsuba_equal_time_vs_reference"] / max(
                summary["rmse_ours_vs_reference"], 1e-30
            )
            if fine is not None:
                # Against our supersampled image: our error without the reference's noise, and
                # Mitsuba's whole error at equal time (uncapped); Mitsuba's own reference
                # against it measures how far the two renderers' models differ (~its noise).
                eq_full = mi_arrays["equal_time_uncapped"] if "equal_time_uncapped" in mi_arrays.files else mi_arrays["equal_time"]
                sup = {
                    "factor": args.supersample,
                    "rmse_ours": _rmse(ours["image"], fine),
                    "rmse_mitsuba_equal_time": _rmse(eq_full, fine),
                    "rmse_mitsuba_reference": _rmse(ref, fine),
                }
                sup["rmse_ratio_mitsuba_over_ours"] = sup["rmse_mitsuba_equal_time"] / max(sup["rmse_ours"], 1e-30)
                summary["vs_supersampled_ours"] = sup
                print(f"RMSE vs our {args.supersample}x supersampled image: ours {sup['rmse_ours']:.3g}, mitsuba at "
                      f"equal time {sup['rmse_mitsuba_equal_time']:.3g} (ratio {sup['rmse_ratio_mitsuba_over_ours']:.1f}), "
                      f"mitsuba's reference {sup['rmse_mitsuba_reference']:.3g}", flush=True)
            print(f"RMSE vs reference: ours {summary['rmse_ours_vs_reference']:.3g}, mitsuba at equal time "
                  f"({mitsuba['equal_time']['spp']} spp in {mitsuba['equal_time']['seconds']:.2f} s"
                  f"{', capped' if mitsuba['equal_time']['capped_at_quarter_of_reference'] else ''}) "
                  f"{summary['rmse_mitsuba_equal_time_vs_reference']:.3g}; "
                  f"reference noise ~{summary['reference_noise_estimate']:.3g}", flush=True)
            if "d_ours" in ours.files:
                summary["gradient_rmse_ours_vs_fd"] = _rmse(ours["d_ours"], ours["d_fd"])
                if "d_mitsuba" in mi_arrays.files:
                    summary["gradient_rmse_mitsuba_projective_vs_fd"] = _rmse(mi_arrays["d_mitsuba"], ours["d_fd"])
                    print(f"d/d(light height) RMSE vs FD: ours {summary['gradient_rmse_ours_vs_fd']:.3g}, "
                          f"mitsuba direct_projective at equal time ({mitsuba['gradient_equal_time']['spp']} spp) "
                          f"{summary['gradient_rmse_mitsuba_projective_vs_fd']:.3g}", flush=True)
            _save_png(ours["image"], mi_arrays["equal_time"], ref, ours["d_ours"] if "d_ours" in ours.files else None,
                      mi_arrays["d_mitsuba"] if "d_mitsuba" in mi_arrays.files else None, Path(args.png))

    commit = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = bool(subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True).stdout.strip())
    out = {
        "benchmark": "torchvec direct lighting (issue 4; paper Table 1 Cow, Fig. 8)",
        "machine": {"cpu": platform.processor() or platform.machine(), "logical_cpus": os.cpu_count(), "python": platform.python_version()},
        "git": {"commit": commit, "dirty": dirty},
        "argv": sys.argv[1:] if argv is None else list(argv),
        "scene": {"cow_triangles": cow_tris, "lights": len(LIGHTS), "size": args.size},
        "paper": PAPER,
        "torchvec": cases,
        "mitsuba": mitsuba,
        "summary": summary,
    }
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    print(f"wrote {args.json}" + ("" if args.no_mitsuba else f" and {args.png}"))


if __name__ == "__main__":
    main()
