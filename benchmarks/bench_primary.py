"""Benchmark of 512x512 primary visibility (issue 3; paper §5.1, Table 1, Fig. 7).

For the 100k-triangle dragon and a generated hairball (``benchmarks/hairball.py``), both
with random per-face colours, it times for each beam tile size (1 = one beam per pixel, as
in the paper) and thread count:

    engine    ``torchvec.pixel_polygons`` on the projected triangles (the C++ part alone)
    forward   ``torchvec.render`` under ``torch.no_grad`` (the paper's "w/o AD")
    fwd+bwd   ``render`` with vertices requiring grad, then ``backward`` of a random-weighted
              sum of the image (the paper's "w/ AD"; one pass gives every vertex's gradient)

and compares the hairball with the paper's anchor: 2.88M triangles in 80 s forward / 90 s
with AD on the 16 hardware threads of an i9-9900K (8 cores).

Every case runs in its own subprocess so that ``OMP_NUM_THREADS`` takes effect and peak
memory (``ru_maxrss``) is the case's own; a case that crashes, runs out of its memory cap
or times out is recorded as such (with the stages it finished) and the others go on.
Results are merged into the JSON (a case measured again replaces the old one), so a long
study can be split over several invocations; ratios are only formed between cases of the
same invocation and the same build of the extension.

On a shared machine another process holding a core makes OpenMP threads wait for each
other (2 threads can then be slower than 1), so each case waits for idle cores, records
how many cores others used while it ran (``others``) and is measured again when that
exceeds ``--contention-cores``.

The default hairball is the paper's size (2.88M triangles); on a 2-core machine a full
grid at that size takes hours and more memory than a 16 GiB cap, so use smaller sizes
(several give a fitted exponent and an extrapolation to 2.88M) or ``--stages engine``.

    python benchmarks/bench_primary.py --quick
    python benchmarks/bench_primary.py --meshes hairball --hairball-triangles 100000 300000 --tiles 1 4 8
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DRAGON = HERE / "data" / "dragon_100k.obj"
RESULTS = HERE / "results" / "primary.json"

# Paper Table 1, Hairball row, and §6: "8-core Intel i9-9900K CPU, hyperthreaded to 16 threads".
PAPER = {"triangles": 2_880_000, "forward_s": 80.0, "ad_s": 90.0, "threads": 16, "cores": 8, "size": 512}
PER_CORE_TARGET = 4.0  # issue 3: at least 4x the paper's throughput per core on the hairball

# One camera for both meshes (each scaled into the unit ball at the origin): a generic
# pose whose view cone just contains the ball.
CAMERA = {"origin": (1.9, 0.8, 2.6), "target": (0.0, 0.0, 0.0), "up": (0.0, 1.0, 0.0), "fov": 38.0}
BACKGROUND = 0.05
PNG_MAX_BYTES = 450_000


def _parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--size", type=int, default=512, help="image width = height in pixels (default 512)")
    p.add_argument("--meshes", nargs="+", default=["dragon", "hairball"], choices=["dragon", "hairball"])
    p.add_argument("--hairball-triangles", type=int, nargs="+", default=[2_880_000],
                   help="hairball size(s), triangles (default 2880000 as the paper's; several give a scaling fit)")
    p.add_argument("--tiles", type=int, nargs="+", default=[1, 4, 8, 16, 32], help="beam tile sizes (1 = per pixel)")
    p.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="thread counts (one subprocess each)")
    p.add_argument("--stages", nargs="+", default=["engine", "forward", "backward"], choices=["engine", "forward", "backward"],
                   help="what to time (default all; 'backward' times forward with grad plus backward)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs per stage, best reported (default 3)")
    p.add_argument("--repeat-budget", type=float, default=20.0,
                   help="stop repeating a stage once it has used this many seconds (default 20)")
    p.add_argument("--per-pixel-size", type=int, default=None,
                   help="image size for the hairball's tile-1 cases when 512^2 per-pixel is too slow; the "
                        "hairball is then also run at that size with --png-tile, for a same-size ratio")
    p.add_argument("--case-timeout", type=float, default=900.0, help="seconds before a case is abandoned (default 900)")
    p.add_argument("--mem-limit-gb", type=float, default=16.0,
                   help="address-space cap per case (the machine is shared; default 16 GiB)")
    p.add_argument("--wait-idle", type=float, default=60.0,
                   help="before each case wait up to this many seconds for the other processes on the machine "
                        "to leave the cores idle (default 60; 0 = do not wait)")
    p.add_argument("--contention-retries", type=int, default=2,
                   help="run a case again (up to this many times) when other processes used more than "
                        "--contention-cores meanwhile; the least contended attempt is kept (default 2)")
    p.add_argument("--contention-cores", type=float, default=0.25, help="see --contention-retries (default 0.25)")
    p.add_argument("--omp-wait-policy", choices=["ACTIVE", "PASSIVE"], default=None,
                   help="OMP_WAIT_POLICY for the cases (default: unset, the runtime's default)")
    p.add_argument("--png-tile", type=int, default=16, help="tile of the cases whose image is saved as PNG")
    p.add_argument("--seed", type=int, default=0, help="seed of the face colours and loss weights")
    p.add_argument("--quick", action="store_true",
                   help="a first look: 100k-triangle hairball, tiles 1 and 16, one repeat")
    p.add_argument("--out", type=Path, default=RESULTS, help=f"JSON output (default {RESULTS.relative_to(HERE.parent)})")
    p.add_argument("--no-merge", action="store_true", help="overwrite the JSON instead of merging into it")
    p.add_argument("--worker", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.quick:
        defaults = p.parse_args([])
        if args.hairball_triangles == defaults.hairball_triangles:
            args.hairball_triangles = [100_000]
        if args.tiles == defaults.tiles:
            args.tiles = [1, 16]
        args.repeats = 1
    return args


# --- one case, in a subprocess -----------------------------------------------------------


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: KiB


def _load(spec):
    """The case's mesh as float64 vertices in the unit ball and int64 faces (torch)."""
    import torch

    if spec["mesh"] == "dragon":
        import torchvec

        m = torchvec.load_mesh(DRAGON, dtype=torch.float64)
        v, f = m.vertices, m.faces
    else:
        sys.path.insert(0, str(HERE))
        import hairball

        vn, fn = hairball.hairball(spec["triangles"])
        v, f = torch.from_numpy(vn), torch.from_numpy(fn)
    v = v - 0.5 * (v.min(0).values + v.max(0).values)
    return v / v.norm(dim=1).max(), f


def _scene(v, f, albedo, size):
    import torch
    import torchvec

    d = torch.float64
    cam = torchvec.Camera.look_at(torch.tensor(CAMERA["origin"], dtype=d), torch.tensor(CAMERA["target"], dtype=d),
                                  torch.tensor(CAMERA["up"], dtype=d), fov=CAMERA["fov"], width=size, height=size)
    mesh = torchvec.Mesh(v, f, torchvec.Diffuse(albedo, name="random_faces"), name="bench")
    return torchvec.Scene([mesh], camera=cam, background=torch.full((3,), BACKGROUND, dtype=d)), mesh


def _timed(fn, repeats: int, budget: float):
    """Best wall time of up to ``repeats`` calls of ``fn`` (fewer once ``budget`` s are used),
    all times, the best call's CPU time over all threads (a check on contention from other
    work on a shared machine), the first call's result and its ProvenanceMismatchWarnings."""
    import warnings

    from torchvec import ProvenanceMismatchWarning

    times, cpu, first, warned = [], [], None, []
    for k in range(repeats):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            c0, t0 = time.process_time(), time.perf_counter()
            out = fn()
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
        if k == 0:
            first = out
            warned = [str(w.message) for w in caught if issubclass(w.category, ProvenanceMismatchWarning)]
        del out
        if sum(times) >= budget:
            break
    return min(times), times, cpu[times.index(min(times))], first, warned


def _warning_vertices(messages) -> int:
    """Vertices replaced by the engine's positions, summed over the warnings' "N of M" counts."""
    return sum(int(m.group(1)) for m in (re.match(r"(\d+) of ", s) for s in messages) if m)


def _srgb8(linear):
    import numpy as np

    c = np.clip(linear, 0.0, 1.0)
    s = np.where(c <= 0.0031308, 12.92 * c, 1.055 * np.power(c, 1 / 2.4) - 0.055)
    return np.round(s * 255).astype(np.uint8)


def _save_png(image, path: Path) -> None:
    """sRGB PNG; random per-face colours compress badly, so a large file is re-saved with an
    adaptive 256-colour palette to stay small enough to commit."""
    from PIL import Image

    img = Image.fromarray(_srgb8(image))
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, optimize=True)
    if path.stat().st_size > PNG_MAX_BYTES:
        img.quantize(256, method=Image.Quantize.MEDIANCUT).save(path, optimize=True)


def run_case(spec) -> dict:
    """Measure one (mesh, size, tile, threads) case; returns a JSON-able dict.

    The dict is also written to ``spec["result"]`` after every stage, so a case that dies
    in a later stage (its memory cap, say) still reports the stages it finished.
    """
    limit = int(spec["mem_limit_gb"] * (1 << 30))
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    import warnings

    import numpy as np
    import torch

    import torchvec
    from torchvec import ProvenanceMismatchWarning

    torch.set_num_threads(spec["threads"])
    size, tile, repeats, budget = spec["size"], spec["tile"], spec["repeats"], spec["repeat_budget"]
    out = {"rss_mb": {}}
    v0, f = _load(spec)
    g = torch.Generator().manual_seed(spec["seed"])
    albedo = torch.rand(f.shape[0], 3, generator=g, dtype=torch.float64)
    weights = torch.rand(size, size, 3, generator=g, dtype=torch.float64)
    scene, mesh = _scene(v0, f, albedo, size)
    out["triangles"] = int(f.shape[0])
    out["rss_mb"]["loaded"] = _rss_mb()
    Path(spec["result"]).write_text(json.dumps(out))

    # Start the OpenMP and torch thread pools outside the timings.
    tiny, _ = _scene(torch.tensor([[-5.0, -5, 0], [5, -5, 0], [0, 5, 0]], dtype=torch.float64),
                     torch.tensor([[0, 1, 2]]), torch.rand(1, 3, dtype=torch.float64), 8)
    torchvec.render(tiny, tile=tile)

    with torch.no_grad():
        best, _, _, proj, _ = _timed(lambda: torchvec.project_scene(scene), repeats, budget)
    out["project_s"] = best
    tris = proj.triangles.detach()
    out["triangles_in_view"] = int(tris.shape[0])
    del proj

    if "engine" in spec["stages"]:
        best, times, cpu, polys, _ = _timed(lambda: torchvec.pixel_polygons(tris, size, size, tile=tile), repeats, budget)
        areas = torchvec.polygon_areas(polys.vertices, polys.offsets)
        out["engine"] = {
            "time_s": best, "times_s": times, "cpu_s": cpu, "polygons": len(polys), "polygon_vertices": int(polys.vertices.shape[0]),
            "foreground_polygons": int((polys.triangle >= 0).sum()),
            "area_sum": float(areas.sum()),  # 4 when the polygons tile the image: a sanity check
        }
        del polys, areas
        out["rss_mb"]["engine"] = _rss_mb()
        Path(spec["result"]).write_text(json.dumps(out))
    del tris

    if "forward" in spec["stages"]:
        with torch.no_grad():
            best, times, cpu, image, warned = _timed(lambda: torchvec.render(scene, tile=tile), repeats, budget)
        out["forward"] = {"time_s": best, "times_s": times, "cpu_s": cpu, "provenance_warnings": len(warned),
                          "provenance_warning_vertices": _warning_vertices(warned)}
        img = image.numpy()
        out["forward"]["image_mean"] = float(img.mean())
        if spec.get("image_npy"):
            np.save(spec["image_npy"], img)
        if spec.get("png"):
            _save_png(img, Path(spec["png"]))
        del image
        out["rss_mb"]["forward"] = _rss_mb()
        Path(spec["result"]).write_text(json.dumps(out))

    if "backward" in spec["stages"]:
        fwd, bwd, tot, cpu, warned, grad = [], [], [], [], None, None
        for _ in range(repeats):
            v = v0.clone().requires_grad_(True)
            mesh.vertices = v
            with warnings.catch_warnings(record=True) as caught:
                warnings.simplefilter("always")
                c0, t0 = time.process_time(), time.perf_counter()
                image = torchvec.render(scene, tile=tile)
                t1 = time.perf_counter()
                (image * weights).sum().backward()
                t2 = time.perf_counter()
            fwd.append(t1 - t0), bwd.append(t2 - t1), tot.append(t2 - t0), cpu.append(time.process_time() - c0)
            if warned is None:
                warned = [str(w.message) for w in caught if issubclass(w.category, ProvenanceMismatchWarning)]
                grad = v.grad
            del image, v
            if sum(tot) >= budget:
                break
        k = min(range(len(tot)), key=tot.__getitem__)
        out["backward"] = {
            "time_s": tot[k], "forward_s": fwd[k], "backward_s": bwd[k], "times_s": tot, "cpu_s": cpu[k],
            "provenance_warnings": len(warned), "provenance_warning_vertices": _warning_vertices(warned),
            "grad_finite": bool(torch.isfinite(grad).all()),
            "grad_nonzero_vertices": int((grad.abs().sum(1) > 0).sum()),
            "grad_norm": float(grad.norm()),
        }
        out["rss_mb"]["backward"] = _rss_mb()
        Path(spec["result"]).write_text(json.dumps(out))
    out["peak_rss_mb"] = _rss_mb()
    return out


def _worker_main(spec_json: str) -> int:
    spec = json.loads(spec_json)
    result = run_case(spec)
    Path(spec["result"]).write_text(json.dumps(result))
    return 0


# --- orchestration -----------------------------------------------------------------------


def _machine():
    import torch

    cpu = platform.processor() or ""
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((ln.split(":", 1)[1].strip() for ln in fh if ln.startswith("model name")), cpu)
    except OSError:  # no /proc/cpuinfo: keep the platform name
        cpu = cpu or "unknown"
    return {"cpu": cpu, "logical_cpus": os.cpu_count(), "python": platform.python_version(), "torch": torch.__version__}


def _git():
    def git(*a):
        r = subprocess.run(["git", *a], cwd=HERE.parent, capture_output=True, text=True)
        return r.stdout.strip() if r.returncode == 0 else None

    status = git("status", "--porcelain", "--untracked-files=no")
    so = sorted((HERE.parent / "torchvec").glob("_C*.so"))
    return {"commit": git("rev-parse", "HEAD"), "dirty": bool(status) if status is not None else None,
            "extension_mtime": time.strftime("%Y-%m-%dT%H:%M:%S", time.localtime(so[0].stat().st_mtime)) if so else None}


def _busy_seconds() -> float:
    """CPU-seconds all processes on the machine have used since boot (/proc/stat)."""
    with open("/proc/stat") as fh:
        f = [int(x) for x in fh.readline().split()[1:]]
    # user nice system idle iowait irq softirq steal ...: everything but idle and iowait.
    return (sum(f[:8]) - f[3] - f[4]) / os.sysconf("SC_CLK_TCK")


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _wait_for_idle(limit: float) -> float:
    """Wait (up to ``limit`` s) until other processes use under 0.2 cores; returns their use then."""
    t_end = time.monotonic() + limit
    while True:
        b0 = _busy_seconds()
        time.sleep(1.0)
        others = _busy_seconds() - b0
        if others < 0.2 or time.monotonic() >= t_end:
            return others


def _key(c) -> tuple:
    return (c["mesh"], c["triangles_target"], c["size"], c["tile"], c["threads"])


def _plan(args):
    """The cases of this invocation, in run order."""
    meshes = []
    for m in args.meshes:
        meshes += [("dragon", 100_000)] if m == "dragon" else [("hairball", n) for n in args.hairball_triangles]
    cases = []
    for mesh, n in meshes:
        for tile in args.tiles:
            size = args.per_pixel_size if (tile == 1 and mesh == "hairball" and args.per_pixel_size) else args.size
            for threads in args.threads:
                cases.append({"mesh": mesh, "triangles_target": n, "size": size, "tile": tile, "threads": threads})
            if size != args.size:  # the same-size tiled companion of a reduced per-pixel case
                for threads in args.threads:
                    cases.append({"mesh": mesh, "triangles_target": n, "size": size, "tile": args.png_tile, "threads": threads})
    seen, unique = set(), []
    for c in cases:
        if _key(c) not in seen:
            seen.add(_key(c))
            unique.append(c)
    return unique


def _run_one(case, args, tmp: Path, png: Path | None) -> dict:
    tag = "_".join(str(x) for x in _key(case))
    spec = {**case, "triangles": case["triangles_target"], "stages": args.stages, "repeats": args.repeats,
            "repeat_budget": args.repeat_budget, "seed": args.seed, "mem_limit_gb": args.mem_limit_gb,
            "result": str(tmp / f"{tag}.json"), "image_npy": str(tmp / f"{tag}.npy"), "png": str(png) if png else None}
    n = str(case["threads"])
    env = {**os.environ, "OMP_NUM_THREADS": n, "MKL_NUM_THREADS": n, "OPENBLAS_NUM_THREADS": n}
    if args.omp_wait_policy:
        env["OMP_WAIT_POLICY"] = args.omp_wait_policy
    # The machine is shared: wait for quiet cores, then record how many cores other
    # processes used while the case ran (all busy CPU time less the case's own).
    idle_others = _wait_for_idle(args.wait_idle) if args.wait_idle > 0 else None
    # The build is recorded per case: the extension may be rebuilt while a long study runs.
    rec = {**case, "omp_wait_policy": args.omp_wait_policy, "others_cores_before": idle_others,
           "started": time.strftime("%Y-%m-%dT%H:%M:%S"), "git": _git()}
    b0, c0, t0 = _busy_seconds(), _children_cpu(), time.perf_counter()
    try:
        r = subprocess.run([sys.executable, __file__, "--worker", json.dumps(spec)], env=env, capture_output=True,
                           text=True, timeout=args.case_timeout)
    except subprocess.TimeoutExpired:
        rec.update(status="timeout", wall_s=time.perf_counter() - t0)
        return rec
    rec["wall_s"] = time.perf_counter() - t0
    rec["others_cores_during"] = max(0.0, (_busy_seconds() - b0) - (_children_cpu() - c0)) / rec["wall_s"]
    done = json.loads(Path(spec["result"]).read_text()) if Path(spec["result"]).exists() else {}
    if r.returncode != 0:
        why = f"signal {-r.returncode}" if r.returncode < 0 else f"exit {r.returncode}"
        stage = next((st for st in ("engine", "forward", "backward") if st in args.stages and st not in done), "set-up")
        rec.update(done, status=f"failed in {stage} ({why})", stderr_tail=r.stderr[-2000:])
        return rec
    rec.update(status="ok", **done)
    if png is not None and "forward" in done and png.exists():
        rec["png"] = png.name  # which case the saved image shows
    return rec


def _fmt(x, spec=".2f"):
    return "-" if x is None else format(x, spec)


def _stage_time(c, stage):
    return (c.get(stage) or {}).get("time_s")


def _same_build(a, b) -> bool:
    """Both cases from one invocation and one build of the extension (ratios need both)."""
    return a.get("run_id") == b.get("run_id") and (a.get("git") or {}).get("extension_mtime") == (b.get("git") or {}).get("extension_mtime")


def summarise(cases) -> dict:
    """Thread scaling, per-pixel vs tiled, the paper comparison and the recommended tile."""
    # Cases that failed in a later stage still count for the stages they finished.
    ok = [c for c in cases if "project_s" in c]
    by_key = {_key(c): c for c in ok}
    scaling, per_pixel = [], []
    for c in ok:
        if c["threads"] == 1:
            for other in ok:
                if _key(other)[:4] == _key(c)[:4] and other["threads"] > 1 and _same_build(other, c):
                    scaling.append({**{k: c[k] for k in ("mesh", "triangles_target", "size", "tile")},
                                    "threads": other["threads"],
                                    **{f"{s}_speedup": (_stage_time(c, s) / _stage_time(other, s)) if _stage_time(c, s) and _stage_time(other, s) else None
                                       for s in ("engine", "forward", "backward")}})
        if c["tile"] == 1:
            for other in ok:
                if _key(other)[:3] == _key(c)[:3] and other["threads"] == c["threads"] and other["tile"] > 1 \
                        and _same_build(other, c):
                    per_pixel.append({**{k: c[k] for k in ("mesh", "triangles_target", "size", "threads")},
                                      "tile": other["tile"],
                                      **{f"{s}_tile1_over_tiled": (_stage_time(c, s) / _stage_time(other, s)) if _stage_time(c, s) and _stage_time(other, s) else None
                                         for s in ("engine", "forward", "backward")}})

    # Paper: 1280 thread-seconds (16 hardware threads x 80 s); 640 on its 8 physical cores.
    paper = []
    for c in ok:
        if c["mesh"] != "hairball" or c["size"] != PAPER["size"]:
            continue
        row = {k: c[k] for k in ("triangles", "size", "tile", "threads")}
        for stage, ref in (("forward", PAPER["forward_s"]), ("backward", PAPER["ad_s"])):
            t = _stage_time(c, stage)
            if t is None:
                continue
            ours = t * c["threads"] / c["triangles"]  # core-seconds per triangle
            row[f"{stage}_core_s"] = t * c["threads"]
            row[f"{stage}_speedup_per_thread"] = ref * PAPER["threads"] / PAPER["triangles"] / ours
            row[f"{stage}_speedup_per_physical_core"] = ref * PAPER["cores"] / PAPER["triangles"] / ours
            # The same from the CPU time actually used: blind to time lost to other processes
            # (and to idle threads), so an upper bound on what an idle machine would give.
            cpu = c[stage].get("cpu_s")
            if cpu:
                row[f"{stage}_speedup_per_thread_cpu"] = ref * PAPER["threads"] / PAPER["triangles"] / (cpu / c["triangles"])
        paper.append(row)

    # Scaling in the hairball size (same image, tile, threads), extrapolated to the paper's.
    import math

    fits = []
    groups = {}
    for c in ok:
        if c["mesh"] == "hairball" and _stage_time(c, "forward"):
            build = (c.get("git") or {}).get("extension_mtime")
            groups.setdefault((c["size"], c["tile"], c["threads"], build), []).append(c)
    for (size, tile, threads, _), cs in sorted(groups.items(), key=lambda kv: kv[0][:3]):
        cs = sorted(cs, key=lambda c: c["triangles"])
        if len(cs) < 2 or cs[0]["triangles"] == cs[-1]["triangles"]:
            continue
        # Least-squares slope of log time against log N, extrapolated from the largest mesh.
        xs = [math.log(c["triangles"]) for c in cs]
        ys = [math.log(_stage_time(c, "forward")) for c in cs]
        mx, my = sum(xs) / len(xs), sum(ys) / len(ys)
        exponent = sum((x - mx) * (y - my) for x, y in zip(xs, ys)) / sum((x - mx) ** 2 for x in xs)
        n1, t1 = cs[-1]["triangles"], _stage_time(cs[-1], "forward")
        t_paper = t1 * (PAPER["triangles"] / n1) ** exponent
        fits.append({"size": size, "tile": tile, "threads": threads, "triangles": [c["triangles"] for c in cs],
                     "forward_s": [_stage_time(c, "forward") for c in cs], "exponent": exponent,
                     "forward_s_at_paper_triangles": t_paper,
                     "speedup_per_thread": PAPER["forward_s"] * PAPER["threads"] / (t_paper * threads)})

    # Recommended tile: least fwd+bwd time (forward where no backward was measured), each
    # mesh's times relative to its own best, averaged over the meshes measured at every tile
    # of the fullest grid, at the largest thread count and the main image size.
    rec = None
    main = [c for c in ok if c["size"] == max((c["size"] for c in ok), default=0)]
    if main:
        tmax = max(c["threads"] for c in main)
        for stage in ("backward", "forward"):
            per_mesh = {}
            for c in main:
                if c["threads"] == tmax and _stage_time(c, stage):
                    per_mesh.setdefault(f"{c['mesh']} {c['triangles_target']}", {})[c["tile"]] = _stage_time(c, stage)
            if not per_mesh:
                continue
            grid = max((set(d) for d in per_mesh.values()), key=len)
            used = {m: d for m, d in per_mesh.items() if grid <= set(d)}
            score = {t: sum(d[t] / min(d[u] for u in grid) for d in used.values()) / len(used) for t in grid}
            best = min(score, key=score.get)
            rec = {"tile": best, "stage": stage, "threads": tmax, "meshes": sorted(used), "mean_time_over_best": score}
            break
    return {"thread_scaling": scaling, "per_pixel_vs_tiled": per_pixel, "paper_comparison": paper,
            "hairball_size_fit": fits, "recommended_tile": rec}


def print_report(cases, summary) -> None:
    print()
    print("primary visibility, random face colours; times in seconds (best of the repeats); cpu/wall of the forward; "
          "others = cores used by other processes meanwhile")
    hdr = (f"{'mesh':>8} {'tris':>9} {'size':>4} {'tile':>4} {'thr':>3} {'status':>7} {'polygons':>11} {'proj':>6} "
           f"{'engine':>7} {'forward':>8} {'fwd+bwd':>8} {'(fwd/bwd)':>14} {'cpu/wall':>8} {'Mtri/s fwd':>10} {'rss GB':>6} {'warn':>5} {'others':>6}")
    print(hdr)
    for c in sorted(cases, key=lambda c: (c["mesh"], c["triangles_target"], -c["size"], c["tile"], c["threads"])):
        status = c.get("status", "?")
        if "project_s" not in c:
            print(f"{c['mesh']:>8} {c['triangles_target']:>9,} {c['size']:>4} {c['tile']:>4} {c['threads']:>3} {status}")
            continue
        eng, fwd, bwd = c.get("engine") or {}, c.get("forward") or {}, c.get("backward") or {}
        split = f"({bwd['forward_s']:.1f}/{bwd['backward_s']:.1f})" if bwd else "-"
        rate = c["triangles"] / fwd["time_s"] / 1e6 if fwd else None
        util = fwd["cpu_s"] / fwd["time_s"] if fwd else None  # ~threads when the cores were free
        warn = (fwd.get("provenance_warnings", 0) + bwd.get("provenance_warnings", 0)) if (fwd or bwd) else None
        print(f"{c['mesh']:>8} {c['triangles']:>9,} {c['size']:>4} {c['tile']:>4} {c['threads']:>3} {status[:7]:>7} "
              f"{eng.get('polygons', 0):>11,} {c['project_s']:>6.2f} {_fmt(eng.get('time_s')):>7} {_fmt(fwd.get('time_s')):>8} "
              f"{_fmt(bwd.get('time_s')):>8} {split:>14} {_fmt(util):>8} {_fmt(rate, '.3f'):>10} {max(c['rss_mb'].values()) / 1024:>6.1f} {_fmt(warn, 'd'):>5} {_fmt(c.get('others_cores_during'), '.1f'):>6}")
    for c in cases:
        if c.get("status") != "ok":
            last = (c.get("stderr_tail") or "").strip().splitlines()[-1:] or [""]
            print(f"  {c['mesh']} {c['triangles_target']:,} {c['size']}^2 tile {c['tile']} x{c['threads']}: {c['status']} {last[0][:160]}")
    if summary["thread_scaling"]:
        print("\nthread scaling (time at 1 thread / time at N threads, same invocation)")
        for s in summary["thread_scaling"]:
            print(f"  {s['mesh']:>8} {s['triangles_target']:>9,} {s['size']:>4}^2 tile {s['tile']:>2} x{s['threads']}: engine "
                  f"{_fmt(s['engine_speedup'])}  forward {_fmt(s['forward_speedup'])}  fwd+bwd {_fmt(s['backward_speedup'])}")
    if summary["per_pixel_vs_tiled"]:
        print("\nper-pixel beams vs tiled (time at tile 1 / time at tile T, same threads, same invocation)")
        for s in summary["per_pixel_vs_tiled"]:
            print(f"  {s['mesh']:>8} {s['triangles_target']:>9,} {s['size']:>4}^2 {s['threads']} thr, vs tile {s['tile']:>2}: engine "
                  f"{_fmt(s['engine_tile1_over_tiled'])}  forward {_fmt(s['forward_tile1_over_tiled'])}  "
                  f"fwd+bwd {_fmt(s['backward_tile1_over_tiled'])}")
    if summary["paper_comparison"]:
        print(f"\nvs the paper's Hairball ({PAPER['triangles']:,} tris, {PAPER['forward_s']:.0f} s / {PAPER['ad_s']:.0f} s with AD, "
              f"{PAPER['threads']} threads on {PAPER['cores']} cores = {PAPER['forward_s'] * PAPER['threads']:.0f} thread-s forward), "
              "per triangle; target >= 4x per thread")
        for r in summary["paper_comparison"]:
            print(f"  hairball {r['triangles']:>9,} tile {r['tile']:>2} x{r['threads']}: forward "
                  f"{_fmt(r.get('forward_speedup_per_thread'))}x per thread ({_fmt(r.get('forward_speedup_per_physical_core'))}x per "
                  f"physical core; {_fmt(r.get('forward_speedup_per_thread_cpu'))}x from CPU time), with AD "
                  f"{_fmt(r.get('backward_speedup_per_thread'))}x per thread ({_fmt(r.get('backward_speedup_per_thread_cpu'))}x from CPU time)")
    for f in summary["hairball_size_fit"]:
        print(f"  fit {f['size']}^2 tile {f['tile']} x{f['threads']}: forward time ~ N^{f['exponent']:.2f} from "
              f"{f['triangles'][0]:,}..{f['triangles'][-1]:,} ({len(f['triangles'])} sizes); extrapolated {f['forward_s_at_paper_triangles']:.0f} s at "
              f"{PAPER['triangles']:,} = {f['speedup_per_thread']:.2f}x the paper per thread")
    rec = summary["recommended_tile"]
    if rec:
        scores = ", ".join(f"{t}: {s:.2f}" for t, s in sorted(rec["mean_time_over_best"].items()))
        print(f"\nrecommended tile: {rec['tile']} ({rec['stage']} time relative to each mesh's best, mean over "
              f"{', '.join(rec['meshes'])}, {rec['threads']} threads: {scores})")


def main(argv=None) -> int:
    args = _parse_args(argv)
    if args.worker:
        return _worker_main(args.worker)
    from tqdm import tqdm

    if "hairball" in args.meshes:
        sys.path.insert(0, str(HERE))
        import hairball

        for n in tqdm(args.hairball_triangles, desc="hairball meshes", unit="mesh", leave=False):
            hairball.hairball(n)  # generate and cache once, outside the timed subprocesses

    plan = _plan(args)
    run_id = time.strftime("%Y-%m-%dT%H:%M:%S")
    # One PNG per mesh (next to the JSON): the largest hairball and the dragon, at the main
    # size, --png-tile, most threads.
    png_for = {}
    for mesh in {c["mesh"] for c in plan}:
        pick = [c for c in plan if c["mesh"] == mesh and c["size"] == args.size and c["threads"] == max(args.threads)]
        if pick:
            pick = max(pick, key=lambda c: (c["triangles_target"], c["tile"] == args.png_tile))
            png_for[_key(pick)] = args.out.parent / f"primary_{mesh}.png"

    results = []
    with tempfile.TemporaryDirectory(prefix="bench_primary_") as tmpdir:
        tmp = Path(tmpdir)
        bar = tqdm(plan, desc="cases", unit="case")
        for case in bar:
            bar.set_postfix_str(f"{case['mesh']} {case['triangles_target']:,} {case['size']}^2 tile {case['tile']} x{case['threads']}")
            # With a core taken by another process, OpenMP threads wait on each other and
            # 2-thread times can exceed 1-thread ones: such attempts are measured again.
            attempts = []
            for _ in range(1 + max(0, args.contention_retries)):
                attempts.append(_run_one(case, args, tmp, png_for.get(_key(case))))
                if attempts[-1]["status"] != "ok" or attempts[-1]["others_cores_during"] <= args.contention_cores:
                    break
            rec = min(attempts, key=lambda r: (r["status"] != "ok", r.get("others_cores_during", 0.0)))
            rec["attempts"] = len(attempts)
            rec["run_id"] = run_id
            results.append(rec)
            if rec["status"] != "ok":
                tqdm.write(f"case {_key(case)}: {rec['status']}")
        # The image must not depend on the tile or thread count: compare with one reference.
        import numpy as np

        for rec in results:
            ref = next((r for r in results if _key(r)[:3] == _key(rec)[:3] and r["status"] == "ok"), None)
            a, b = (tmp / ("_".join(str(x) for x in _key(r)) + ".npy") for r in (rec, ref or rec))
            if rec["status"] == "ok" and ref is not None and a.exists() and b.exists():
                rec["image_max_abs_diff_vs"] = {"tile": ref["tile"], "threads": ref["threads"],
                                                "value": float(np.abs(np.load(a) - np.load(b)).max())}

    cases = results
    if not args.no_merge and args.out.exists():
        old = json.loads(args.out.read_text()).get("cases", [])
        new_keys = {_key(c) for c in results}
        cases = [c for c in old if _key(c) not in new_keys] + results
    summary = summarise(cases)
    out = {
        "benchmark": "torchvec primary visibility (issue 3; paper Table 1 Hairball, Fig. 7)",
        "machine": _machine(),
        "git": _git(),
        "camera": CAMERA,
        "paper": PAPER,
        "per_core_target": PER_CORE_TARGET,
        "last_invocation": {"run_id": run_id, "argv": sys.argv[1:] if argv is None else list(argv)},
        "cases": cases,
        "summary": summary,
    }
    # Written before the report is printed: the measurements are the expensive part.
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = args.out.with_suffix(".json.tmp")
    tmp_out.write_text(json.dumps(out, indent=2) + "\n")
    tmp_out.replace(args.out)
    print_report(cases, summary)
    print(f"\nwrote {args.out}" + "".join(f" and {p}" for p in png_for.values() if p.exists()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
