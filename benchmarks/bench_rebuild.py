"""Before/after benchmark of the renderer's differentiable half: provenance rebuild + areas.

Compares, on one scene of ``bench_primary`` (the dragon by default, 512x512):

    torch   ``torchvec.provenance.recompute_vertices`` + the torch shoelace areas (the
            renderer's path before the fused kernels; reproduced here by patching them in)
    fused   ``torchvec.rebuild_vertices`` (C++) + ``torchvec::polygon_areas`` (C++)

and times, for each thread count, both the stage alone (rebuild + areas on the engine's
output, forward and forward+backward) and the whole ``torchvec.render`` (forward under
``no_grad``, forward+backward with vertices requiring grad). Peak memory is the resident
high-water mark (``VmHWM``, reset through ``/proc/self/clear_refs`` before each measure,
after ``malloc_trim``) above the resident size when the measure starts, so it is the stage's own. Each (impl,
threads) case runs in its own subprocess, interleaved, so ``OMP_NUM_THREADS`` applies.

    python benchmarks/bench_rebuild.py                       # dragon 512^2 tile 8, 1 and 2 threads
    python benchmarks/bench_rebuild.py --mesh hairball --hairball-triangles 100000
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results" / "rebuild.json"
IMPLS = ("torch", "fused")


def _rss_kb(field: str) -> int:
    with open("/proc/self/status") as fh:
        return int(re.search(rf"{field}:\s+(\d+)", fh.read()).group(1))


def _measure(fn, repeats: int):
    """Best wall time of ``fn`` and its peak resident memory above the start, in MB."""
    import ctypes
    import gc

    libc = ctypes.CDLL("libc.so.6")
    best, peak = float("inf"), 0.0
    for _ in range(repeats):
        gc.collect()
        libc.malloc_trim(0)  # hand freed heap back, so that RSS is the live data only
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")  # reset VmHWM to the current RSS
        base = _rss_kb("VmRSS")
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
        peak = max(peak, (_rss_kb("VmHWM") - base) / 1024.0)
    return best, peak


def run_case(spec) -> dict:
    import torch

    import torchvec
    from torchvec.provenance import recompute_vertices

    # the modules themselves (torchvec.render is also the name of the function)
    integrals, render_module = sys.modules["torchvec.integrals"], sys.modules["torchvec.render"]

    sys.path.insert(0, str(HERE))
    import bench_primary

    torch.set_num_threads(spec["threads"])
    if spec["impl"] == "torch":
        render_module.rebuild_vertices = recompute_vertices
        integrals._native = lambda vertices: False
    rebuild = render_module.rebuild_vertices
    size, tile, repeats = spec["size"], spec["tile"], spec["repeats"]
    v0, f = bench_primary._load({"mesh": spec["mesh"], "triangles": spec["triangles"]})
    g = torch.Generator().manual_seed(0)
    albedo = torch.rand(f.shape[0], 3, generator=g, dtype=torch.float64)
    weights = torch.rand(size, size, 3, generator=g, dtype=torch.float64)
    scene, mesh = bench_primary._scene(v0, f, albedo, size)
    tris = torchvec.project_scene(scene).triangles.detach()
    out = {}
    t0 = time.perf_counter()
    polys = torchvec.pixel_polygons(tris, size, size, tile=tile)
    out["engine_s"] = time.perf_counter() - t0
    out["polygons"], out["vertices"] = len(polys), int(polys.vertices.shape[0])
    window = torch.tensor(render_module._IMAGE_WINDOW, dtype=torch.float64)
    area_w = torch.rand(len(polys), generator=g, dtype=torch.float64)

    def stage_forward():
        with torch.no_grad():
            torchvec.polygon_areas(rebuild(polys.provenance, tris, window, grid=polys.grid), polys.offsets)

    def stage_backward():
        t = tris.clone().requires_grad_()
        area = torchvec.polygon_areas(rebuild(polys.provenance, t, window, grid=polys.grid), polys.offsets)
        (area * area_w).sum().backward()

    def render_forward():
        with torch.no_grad():
            torchvec.render(scene, tile=tile)

    def render_backward():
        mesh.vertices = v0.clone().requires_grad_(True)
        (torchvec.render(scene, tile=tile) * weights).sum().backward()

    for name, fn in (("stage_forward", stage_forward), ("stage_fwd_bwd", stage_backward),
                     ("render_forward", render_forward), ("render_fwd_bwd", render_backward)):
        fn()  # warm-up (thread pools, allocator)
        t, mb = _measure(fn, repeats)
        out[name] = {"time_s": t, "peak_mb": mb}
    out["peak_rss_mb"] = _rss_kb("VmPeak") / 1024.0
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--mesh", default="dragon", choices=["dragon", "hairball"])
    p.add_argument("--hairball-triangles", type=int, default=100_000)
    p.add_argument("--size", type=int, default=512)
    p.add_argument("--tile", type=int, default=8)
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--rounds", type=int, default=2, help="interleaved rounds of all cases; best kept (default 2)")
    p.add_argument("--out", type=Path, default=RESULTS)
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.worker:
        print(json.dumps(run_case(json.loads(args.worker))))
        return 0
    cases = {}
    for _ in range(args.rounds):
        for threads in args.threads:
            for impl in IMPLS:
                spec = {"mesh": args.mesh, "triangles": args.hairball_triangles, "size": args.size, "tile": args.tile,
                        "threads": threads, "impl": impl, "repeats": args.repeats}
                env = {**os.environ, "OMP_NUM_THREADS": str(threads)}
                proc = subprocess.run([sys.executable, __file__, "--worker", json.dumps(spec)], env=env,
                                      capture_output=True, text=True)
                if proc.returncode != 0:
                    rec = {"status": f"failed (exit {proc.returncode})", "stderr_tail": proc.stderr[-2000:]}
                else:
                    rec = {"status": "ok", **json.loads(proc.stdout.strip().splitlines()[-1])}
                key = (impl, threads)
                old = cases.get(key)
                if old is None or old["status"] != "ok":
                    cases[key] = {**spec, **rec}
                elif rec["status"] == "ok":  # keep the best time of each measure over the rounds
                    for m in ("stage_forward", "stage_fwd_bwd", "render_forward", "render_fwd_bwd"):
                        if rec[m]["time_s"] < old[m]["time_s"]:
                            old[m]["time_s"] = rec[m]["time_s"]
                        old[m]["peak_mb"] = max(old[m]["peak_mb"], rec[m]["peak_mb"])
    rows = list(cases.values())
    print(f"\n{args.mesh} {args.size}^2 tile {args.tile}: time s (peak MB above start), best over rounds")
    print(f"{'impl':>6} {'thr':>3} {'vertices':>10} {'engine':>7} {'stage fwd':>17} {'stage fwd+bwd':>17} "
          f"{'render fwd':>17} {'render fwd+bwd':>17}")
    for r in sorted(rows, key=lambda r: (r["threads"], r["impl"])):
        if r["status"] != "ok":
            print(f"{r['impl']:>6} {r['threads']:>3} {r['status']}: {r['stderr_tail'][-300:]}")
            continue
        cells = " ".join(f"{r[m]['time_s']:>8.3f} ({r[m]['peak_mb']:>6.0f})" for m in
                         ("stage_forward", "stage_fwd_bwd", "render_forward", "render_fwd_bwd"))
        print(f"{r['impl']:>6} {r['threads']:>3} {r['vertices']:>10,} {r['engine_s']:>7.3f} {cells}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"argv": sys.argv[1:] if argv is None else list(argv),
                                    "run": time.strftime("%Y-%m-%dT%H:%M:%S"), "cases": rows}, indent=2) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
