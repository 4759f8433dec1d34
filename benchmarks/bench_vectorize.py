"""Benchmark of ``torchvec.vectorize``: the whole dragon in one beam (paper Fig. 14).

For the 100k-triangle dragon, copies simplified by vertex clustering, and copies
subdivided 4x and 16x (to 1.6M triangles), it times one insertion of every triangle
into one beam on one core, reports triangles per second and polygons out, and fits the
exponent of time against triangle count in log-log. It also compares merge_convex on and
off, split_penetrating on and off, and the default front-to-back insertion against mesh
and random order.

Targets (issue 2): exponent <= 1.1 and >= 1M inserted triangles per second on one core.

    python benchmarks/bench_vectorize.py            # full run, writes results/vectorize.json
    python benchmarks/bench_vectorize.py --quick    # small sizes, one repeat

Derived meshes are cached as .npz under benchmarks/data/cache/ (git-ignored).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DATA = HERE / "data"
CACHE = DATA / "cache"
RESULTS = HERE / "results" / "vectorize.json"
DRAGON = DATA / "dragon_100k.obj"
BASE_TRIANGLES = 100_000

EXPONENT_TARGET = 1.1
RATE_TARGET = 1e6


def _parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument(
        "--sizes",
        nargs="+",
        default=None,
        help="mesh sizes: 'base' (100k), 'sub1' (400k), 'sub2' (1.6M), 'simpN' (about N triangles, by vertex "
        "clustering) or a plain number N (the nearest of those); default: simp25000 simp50000 base sub1 sub2",
    )
    p.add_argument("--repeats", type=int, default=3, help="timed runs per size; the best is reported (default 3)")
    p.add_argument("--quick", action="store_true", help="sizes simp25000 simp50000 base, one repeat, variants at 50k")
    p.add_argument("--threads", type=int, default=1, help="torch/OpenMP threads (default 1: per-core numbers)")
    p.add_argument("--variant-size", default=None, help="size for the option/order comparisons (default base)")
    p.add_argument("--no-variants", action="store_true", help="skip the option and order comparisons")
    p.add_argument("--out", type=Path, default=RESULTS, help=f"JSON output (default {RESULTS.relative_to(HERE.parent)})")
    return p.parse_args(argv)


# --- meshes -------------------------------------------------------------------------


def _load_base():
    import trimesh

    mesh = trimesh.load(DRAGON, process=False, force="mesh")
    return mesh.vertices.astype("float64"), mesh.faces.astype("int64")


def _cached(name: str, build):
    import numpy as np

    path = CACHE / f"dragon_{name}.npz"
    if path.exists():
        with np.load(path) as z:
            return z["vertices"], z["faces"]
    v, f = build()
    CACHE.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, vertices=v, faces=f)
    tmp.replace(path)
    return v, f


def _subdivided(level: int):
    import trimesh

    if level == 0:
        return _load_base()

    def build():
        v, f = _subdivided(level - 1)
        return trimesh.remesh.subdivide(v, f)

    return _cached(f"sub{level}", build)


def _cluster(v, f, cell: float):
    """Vertex-clustering simplification: merge vertices sharing a grid cell of size ``cell``."""
    import numpy as np

    key = np.floor((v - v.min(axis=0)) / cell).astype(np.int64)
    _, rep, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    counts = np.bincount(inv)
    nv = np.stack([np.bincount(inv, weights=v[:, k]) / counts for k in range(3)], axis=1)
    nf = inv[f]
    keep = (nf[:, 0] != nf[:, 1]) & (nf[:, 1] != nf[:, 2]) & (nf[:, 2] != nf[:, 0])
    nf = nf[keep]
    nf = nf[np.unique(np.sort(nf, axis=1), axis=0, return_index=True)[1]]
    return nv, nf


def _simplified(target: int):
    """About ``target`` triangles, by bisecting the clustering cell size."""

    def build():
        v, f = _load_base()
        extent = float((v.max(axis=0) - v.min(axis=0)).max())
        lo, hi = extent * 1e-4, extent * 0.2
        best = None
        for _ in range(30):
            mid = (lo * hi) ** 0.5
            nv, nf = _cluster(v, f, mid)
            if best is None or abs(len(nf) - target) < abs(len(best[1]) - target):
                best = (nv, nf)
            if abs(len(nf) - target) <= 0.02 * target:
                break
            lo, hi = (mid, hi) if len(nf) > target else (lo, mid)
        return best

    return _cached(f"simp{target}", build)


def mesh_for(size: str):
    if size == "base":
        return _load_base()
    if size.startswith("sub"):
        return _subdivided(int(size[3:]))
    if size.startswith("simp"):
        return _simplified(int(size[4:]))
    n = int(size)
    if n >= BASE_TRIANGLES:
        level = 0
        while BASE_TRIANGLES * 4 ** (level + 1) <= n * 2:
            level += 1
        return _subdivided(level)
    return _simplified(n)


# --- projection -------------------------------------------------------------------------


def perspective(vertices, faces, fill: float = 0.95, distance: float = 2.5):
    """One beam covering the model: a pinhole camera on the +z axis looking at the model's
    centre, field of view fitted so the projection spans ``fill`` of the window.
    Depth is OpenGL NDC depth (affine in 1/w, hence in screen space), smaller = nearer."""
    import numpy as np

    v = np.asarray(vertices, dtype=np.float64)
    lo, hi = v.min(axis=0), v.max(axis=0)
    v = (v - 0.5 * (lo + hi)) / (0.5 * np.linalg.norm(hi - lo))
    w = distance - v[:, 2]
    sx, sy = v[:, 0] / w, v[:, 1] / w
    focal = fill / max(np.abs(sx).max(), np.abs(sy).max())
    near, far = distance - 1.0, distance + 1.0
    depth = (far + near) / (far - near) - 2.0 * far * near / ((far - near) * w)
    return np.stack([focal * sx, focal * sy, depth], axis=1)[np.asarray(faces)]


# --- timing -------------------------------------------------------------------------------


def time_vectorize(tri, repeats: int, **kw):
    """Best-of-``repeats`` wall and CPU (this process) times of one vectorize call, its
    polygon count and area sum. On a shared machine the CPU time is the per-core cost;
    wall time also counts the time other processes held the core."""
    import torchvec

    times, cpu = [], []
    vis = None
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        vis = torchvec.vectorize(tri, **kw)
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return min(times), times, min(cpu), cpu, len(vis), float(vis.areas().sum())


def fit_exponent(ns, ts) -> float:
    import numpy as np

    if len(ns) < 2:
        return float("nan")
    slope, _ = np.polyfit(np.log(np.asarray(ns, dtype=np.float64)), np.log(np.asarray(ts, dtype=np.float64)), 1)
    return float(slope)


def _machine():
    import torch

    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:  # no /proc/cpuinfo: keep the platform name
        cpu = cpu or "unknown"
    return {
        "cpu": cpu,
        "logical_cpus": os.cpu_count(),
        "python": platform.python_version(),
        "torch": torch.__version__,
        "torch_threads": torch.get_num_threads(),
    }


def main(argv=None) -> int:
    args = _parse_args(argv)
    # Per-core numbers: pin OpenMP before torch (and the extension) start their pools.
    os.environ.setdefault("OMP_NUM_THREADS", str(args.threads))
    import numpy as np
    import torch
    from tqdm import tqdm

    import torchvec

    torch.set_num_threads(args.threads)
    sizes = args.sizes or (["simp25000", "simp50000", "base"] if args.quick else ["simp25000", "simp50000", "base", "sub1", "sub2"])
    repeats = 1 if args.quick else args.repeats
    variant_size = args.variant_size or ("simp50000" if args.quick else "base")

    rows = []
    keep = {}
    for size in tqdm(sizes, desc="sizes", unit="mesh"):
        v, f = mesh_for(size)
        tri = torch.from_numpy(perspective(v, f))
        best, times, best_cpu, cpu, polys, area = time_vectorize(tri, repeats)
        rows.append(
            {
                "size": size,
                "triangles": int(tri.shape[0]),
                "time_s": best,
                "times_s": times,
                "triangles_per_s": tri.shape[0] / best,
                "cpu_s": best_cpu,
                "cpu_times_s": cpu,
                "triangles_per_cpu_s": tri.shape[0] / best_cpu,
                "polygons": polys,
                "area_sum": area,  # 4 when the output tiles the window: a sanity check
            }
        )
        if size == variant_size:
            keep["tri"] = tri
    exponent = fit_exponent([r["triangles"] for r in rows], [r["time_s"] for r in rows])
    rate = min(r["triangles_per_s"] for r in rows)
    cpu_rate = min(r["triangles_per_cpu_s"] for r in rows)

    variants = []
    if not args.no_variants:
        tri = keep.get("tri")
        if tri is None:
            v, f = mesh_for(variant_size)
            tri = torch.from_numpy(perspective(v, f))
        perm = torch.from_numpy(np.random.default_rng(0).permutation(tri.shape[0]))
        cases = [
            ("default (split on, merge off, depth order)", tri, {}),
            ("merge_convex=True", tri, {"merge_convex": True}),
            ("split_penetrating=False", tri, {"split_penetrating": False}),
            ("mesh order (insertion_order='given')", tri, {"insertion_order": "given"}),
            ("random order (insertion_order='given')", tri[perm], {"insertion_order": "given"}),
        ]
        for name, t, kw in tqdm(cases, desc="variants", unit="case"):
            best, times, best_cpu, cpu, polys, area = time_vectorize(t, repeats, **kw)
            variants.append(
                {"case": name, "size": variant_size, "triangles": int(t.shape[0]), "time_s": best, "times_s": times,
                 "triangles_per_s": t.shape[0] / best, "cpu_s": best_cpu, "triangles_per_cpu_s": t.shape[0] / best_cpu,
                 "polygons": polys, "area_sum": area}
            )

    out = {
        "benchmark": "torchvec.vectorize, dragon in one beam (paper Fig. 14)",
        "machine": _machine(),
        "threads": args.threads,
        "repeats": repeats,
        "sizes": rows,
        "exponent": exponent,
        "targets": {
            "exponent_max": EXPONENT_TARGET,
            "exponent_met": None if np.isnan(exponent) else bool(exponent <= EXPONENT_TARGET),
            "triangles_per_s_min": RATE_TARGET,
            "slowest_triangles_per_s": rate,
            "slowest_triangles_per_cpu_s": cpu_rate,
            "rate_met": bool(rate >= RATE_TARGET),
        },
        "variants": variants,
    }

    print()
    print(f"torchvec.vectorize, dragon in one beam, {args.threads} thread(s), best of {repeats}")
    print(f"{'size':>10} {'triangles':>10} {'time (s)':>9} {'tri/s/core':>11} {'cpu (s)':>8} {'tri/cpu-s':>10} {'polygons':>9} {'area sum':>12}")
    for r in rows:
        print(f"{r['size']:>10} {r['triangles']:>10,} {r['time_s']:>9.3f} {r['triangles_per_s']:>11,.0f} {r['cpu_s']:>8.3f} "
              f"{r['triangles_per_cpu_s']:>10,.0f} {r['polygons']:>9,} {r['area_sum']:>12.9f}")
    if np.isnan(exponent):
        print("fitted exponent of time vs N: n/a (needs two sizes or more)")
    else:
        verdict = "met" if exponent <= EXPONENT_TARGET else "NOT met"
        print(f"fitted exponent of time vs N: {exponent:.3f}  (target <= {EXPONENT_TARGET}: {verdict})")
    print(f"slowest rate: {rate:,.0f} triangles/s on one core  (target >= {RATE_TARGET:,.0f}: {'met' if rate >= RATE_TARGET else 'NOT met'}); "
          f"{cpu_rate:,.0f} per CPU-second")
    if variants:
        print()
        print(f"options and order at {variant_size} ({variants[0]['triangles']:,} triangles)")
        print(f"{'case':>42} {'time (s)':>9} {'tri/s/core':>11} {'cpu (s)':>8} {'polygons':>9} {'area sum':>12}")
        for r in variants:
            print(f"{r['case']:>42} {r['time_s']:>9.3f} {r['triangles_per_s']:>11,.0f} {r['cpu_s']:>8.3f} {r['polygons']:>9,} {r['area_sum']:>12.9f}")

    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=2) + "\n")
    print(f"\nwrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
