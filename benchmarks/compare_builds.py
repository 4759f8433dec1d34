"""Wall time of two or more builds of the C++ engine, measured side by side in one process.

This VM's wall times drift by 10-25% within minutes, so timing one build and then another
cannot tell a few percent apart, and callgrind's instruction counts miss what costs time
without instructions (mispredicted branches, cache misses). This builds each revision's
C++ sources into a library of its own, with the ops registered under their own namespace
(``torch.ops.tvcmp0``, ``torch.classes.tvcmp1``, ...), loads them all into one process,
checks that they give the same outputs, and calls them in turn, round after round (the
order reversed every other round): each round's builds see the same machine, so the
median of the per-round ratios is steady where the times themselves are not.

    python benchmarks/compare_builds.py c3a4475 WORKTREE                      # the dragon, 100k
    python benchmarks/compare_builds.py HEAD~3 HEAD --workload beam --inputs in64.pt

Revisions are anything ``git rev-parse`` takes, or ``WORKTREE`` (the checkout as it is).
``--workload dragon`` times one ``vectorize`` call on the dragon in one beam (as
``bench_vectorize``; ``--size``), ``beam`` the traced shadow-beam pass over saved inputs
(``beam_instructions.py --save``; ``--inputs``). Libraries are cached by commit under
``--cache``; the working tree is built afresh every run. The first revision is the base.
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
WORKTREE = "WORKTREE"


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], cwd=ROOT, check=True, capture_output=True, text=True).stdout.strip()


def _flags(src: Path) -> list[str]:
    from torch.utils.cpp_extension import include_paths

    # setup.py's release flags (the -g of setuptools' defaults changes no code).
    return (["-O3", "-DNDEBUG", "-fwrapv", "-fPIC", "-std=c++17", "-fopenmp", "-DTORCHVEC_WITH_OPENMP",
             "-fvisibility=hidden", "-fvisibility-inlines-hidden", f"-I{src / 'csrc'}"]
            + [f"-I{p}" for p in include_paths()])


def _renamed_glue(text: str, ns: str) -> str:
    """The torch glue of one file with its registrations under namespace ``ns``."""
    text = text.replace("TORCH_LIBRARY_FRAGMENT(torchvec,", f"TORCH_LIBRARY_FRAGMENT({ns},")
    text = text.replace("TORCH_LIBRARY_IMPL(torchvec,", f"TORCH_LIBRARY_IMPL({ns},")
    text = text.replace('torch::schema("torchvec::', f'torch::schema("{ns}::')
    # torch finds a custom class by its C++ type: each library's must be a type of its own.
    return text.replace("SceneBvhClass", f"SceneBvhClass_{ns}")


def build(src: Path, ns: str, out_dir: Path, jobs: int) -> Path:
    """Compiles ``src``'s csrc/ (not the Python module) into ``out_dir/lib{ns}.so``."""
    from torch.utils.cpp_extension import library_paths

    objs = out_dir / "obj"
    objs.mkdir(parents=True, exist_ok=True)
    sources = sorted((src / "csrc" / "core").glob("*.cpp"))
    for f in sorted((src / "csrc" / "torch").glob("*.cpp")):
        if f.name == "module.cpp":  # the Python module's init: not needed to reach the ops
            continue
        glue = objs / f"glue_{f.name}"
        glue.write_text(_renamed_glue(f.read_text(), ns))
        sources.append(glue)
    flags = _flags(src)

    def compile_one(f: Path) -> Path:
        obj = objs / (f.stem + ".o")
        subprocess.run(["g++", *flags, "-c", str(f), "-o", str(obj)], check=True, capture_output=True, text=True)
        return obj

    with ThreadPoolExecutor(jobs) as pool:
        built = list(pool.map(compile_one, sources))
    lib = out_dir / f"lib{ns}.so"
    libs = [f"-L{p}" for p in library_paths()] + ["-lc10", "-ltorch", "-ltorch_cpu"]
    subprocess.run(["g++", "-shared", *map(str, built), *libs, "-fopenmp", "-o", str(lib)], check=True)
    return lib


def library_for(rev: str, ns: str, cache: Path, jobs: int) -> Path:
    """A library of revision ``rev``'s sources with its ops under ``ns`` (cached by commit)."""
    if rev == WORKTREE:
        out = Path(tempfile.mkdtemp(prefix="tvcmp-worktree-"))
        return build(ROOT, ns, out, jobs)
    commit = _git("rev-parse", "--verify", rev + "^{commit}")
    key = hashlib.sha1(f"{commit} {ns}".encode()).hexdigest()[:16]
    out = cache / key
    lib = out / f"lib{ns}.so"
    if lib.exists():
        return lib
    tree = Path(tempfile.mkdtemp(prefix="tvcmp-src-"))
    subprocess.run(["git", "worktree", "add", "--detach", "-q", str(tree), commit], cwd=ROOT, check=True)
    try:
        return build(tree, ns, out, jobs)
    finally:
        subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, check=False)
        shutil.rmtree(tree, ignore_errors=True)


def dragon_runner(ns: str, size: str):
    import torch

    sys.path.insert(0, str(HERE))
    import bench_vectorize as bv

    vertices, faces = bv.mesh_for(size)
    tri = torch.from_numpy(bv.perspective(vertices, faces)).contiguous()
    labels = torch.arange(tri.shape[0], dtype=torch.int64)
    window = torch.tensor([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]], dtype=torch.float64)
    op = getattr(torch.ops, ns).vectorize
    # torchvec.vectorize's defaults: split penetrating, no convex merging, depth order.
    return lambda: op(tri, labels, window, True, False, True)


def beam_runner(ns: str, inputs: Path):
    import torch

    sys.path.insert(0, str(ROOT))
    from torchvec import shadow_beams as sb

    d = torch.load(inputs)
    tri = d["triangles"].contiguous()
    chunks = list(sb._set_up_chunks(tri, d["emitter"], d["points"].contiguous(), d["normals"].contiguous(), d["own"],
                                    d["interior"], sb._POINTS_PER_TRACED_CHUNK))
    tree = getattr(torch.classes, ns).SceneBVH(tri)

    def run():
        out = []
        for _, p, n, o, beams in chunks:
            point, light, frame, window, hull, hull_size, near, far, _ = beams
            if point.shape[0]:
                out += tree.shadow_beam_polygons(tri, d["emitter"], p, n, o, point, light, frame, window, hull,
                                                 hull_size, near, far, True, d["closed"], d["neighbors"], d["interior"])
        return out

    return run


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("revisions", nargs="+", help=f"git revisions or {WORKTREE}; the first is the base")
    p.add_argument("--workload", choices=("dragon", "beam"), default="dragon")
    p.add_argument("--size", default="base", help="dragon size, as bench_vectorize's --sizes (default base: 100k)")
    p.add_argument("--inputs", type=Path, help="beam workload: inputs saved by beam_instructions.py --save")
    p.add_argument("--rounds", type=int, default=30, help="timed rounds (default 30)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="parallel compiles")
    p.add_argument("--cache", type=Path, default=Path(tempfile.gettempdir()) / "torchvec-compare-builds")
    args = p.parse_args(argv)
    if len(args.revisions) < 2:
        p.error("give at least two revisions")
    if args.workload == "beam" and args.inputs is None:
        p.error("--workload beam needs --inputs (python benchmarks/beam_instructions.py --size 64 --save F)")

    import torch

    torch.set_num_threads(1)
    names = [f"tvcmp{k}" for k in range(len(args.revisions))]
    for rev, ns in zip(args.revisions, names):
        t0 = time.perf_counter()
        lib = library_for(rev, ns, args.cache, args.jobs)
        torch.ops.load_library(str(lib))
        print(f"{ns} = {rev}: {lib} ({time.perf_counter() - t0:.0f} s)", flush=True)
    make = (lambda ns: dragon_runner(ns, args.size)) if args.workload == "dragon" else (lambda ns: beam_runner(ns, args.inputs))
    runs = [make(ns) for ns in names]

    # Same outputs (tensors, bitwise), or the timings compare different work.
    first = runs[0]()
    for rev, run in zip(args.revisions[1:], runs[1:]):
        same = all(torch.equal(a, b) for a, b in zip(first, run()))
        print(f"{rev}: outputs {'bitwise the same as' if same else 'DIFFERENT from'} {args.revisions[0]}'s")

    times = [[] for _ in names]
    for r in range(args.rounds):
        order = range(len(names)) if r % 2 == 0 else reversed(range(len(names)))
        for k in order:
            c = time.process_time()
            runs[k]()
            times[k].append(time.process_time() - c)
    print(f"\n{args.workload}, {args.rounds} rounds, CPU seconds of one run (one thread)")
    print(f"{'revision':>16}  {'min':>9}  {'median':>9}  {'paired ratio to base: median [q25, q75]':>42}")
    for k, rev in enumerate(args.revisions):
        t = sorted(times[k])
        ratio = ""
        if k:
            rs = sorted(b / a for a, b in zip(times[0], times[k]))
            ratio = f"{statistics.median(rs):.4f} [{rs[len(rs) // 4]:.4f}, {rs[(3 * len(rs)) // 4]:.4f}]"
        print(f"{rev:>16}  {t[0] * 1e3:7.1f}ms  {statistics.median(t) * 1e3:7.1f}ms  {ratio:>42}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
