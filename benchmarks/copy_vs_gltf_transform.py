#!/usr/bin/env python
"""Benchmark: ``hoconv copy big.glb out.glb`` against ``gltf-transform copy big.glb out2.glb``.

Generates (deterministically, seeded) a ~50 MB GLB with many meshes (POSITION, NORMAL, TEXCOORD_0,
indices), materials, a node hierarchy and a long TRS animation, then times both tools as
subprocesses (wall time including start-up, best of N) and measures their peak RSS
(``/usr/bin/time -v`` when available, else ``getrusage(RUSAGE_CHILDREN)`` in a fresh Python
wrapper process). Checks hoconv's output is lossless (tests/lossless.py). Prints a table and
writes benchmarks/results/copy_vs_gltf_transform.json.

    python benchmarks/copy_vs_gltf_transform.py            # defaults: 400 meshes, 60 s @ 60 fps
    python benchmarks/copy_vs_gltf_transform.py --profile  # + cProfile of an in-process hoconv copy
    python benchmarks/copy_vs_gltf_transform.py --meshes 40 --seconds 6 --repeat 1   # quick

Needs ``npm ci --prefix tests/js`` (for gltf-transform) and the hoconv console script.
"""
from __future__ import annotations

import argparse
import cProfile
import io
import json
import os
import platform
import pstats
import shutil
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT / "tests"))

import lossless  # noqa: E402  (tests/lossless.py: the same check as the test suite's assert_lossless)

FLOAT, USHORT, UINT = 5126, 5123, 5125


# ------------------------------------------------------------------------------------------------
# the asset
# ------------------------------------------------------------------------------------------------
class _Bin:
    def __init__(self):
        self.parts, self.size, self.views, self.accessors = [], 0, [], []

    def add(self, arr: np.ndarray, component: int, type_: str, target=None, minmax=False) -> int:
        data = np.ascontiguousarray(arr).tobytes()
        pad = -self.size % 4
        if pad:
            self.parts.append(b"\0" * pad)
            self.size += pad
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target:
            view["target"] = target
        self.views.append(view)
        self.parts.append(data)
        self.size += len(data)
        acc = {"bufferView": len(self.views) - 1, "componentType": component, "count": int(len(arr)), "type": type_}
        if minmax:
            a2 = arr.reshape(len(arr), -1)
            acc["min"] = [float(x) for x in a2.min(axis=0)]
            acc["max"] = [float(x) for x in a2.max(axis=0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _grid(n: int, rng: np.random.Generator):
    u, v = np.meshgrid(np.linspace(0, 1, n, dtype=np.float32), np.linspace(0, 1, n, dtype=np.float32))
    z = (0.05 * rng.standard_normal((n, n))).astype(np.float32)
    pos = np.stack([u - 0.5, v - 0.5, z], axis=-1).reshape(-1, 3)
    nrm = np.zeros_like(pos)
    nrm[:, 2] = 1.0
    nrm += 0.1 * rng.standard_normal(nrm.shape).astype(np.float32)
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    uv = np.stack([u, v], axis=-1).reshape(-1, 2)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1], i[:-1, 1:], i[1:, :-1], i[1:, 1:]
    tri = np.stack([a, b, d, a, d, c], axis=-1).reshape(-1)
    idx = tri.astype(np.uint16 if n * n < 65536 else np.uint32)
    return pos.astype(np.float32), nrm.astype(np.float32), uv, idx


def _quat(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = axis / np.linalg.norm(axis)
    s = np.sin(angle / 2)[:, None]
    return np.concatenate([axis[None, :] * s, np.cos(angle / 2)[:, None]], axis=1).astype(np.float32)


def make_asset(path: Path, *, meshes=400, grid=36, groups=20, animated=200, seconds=60.0, fps=60.0,
               materials=16, seed=20240611) -> dict:
    """Write the benchmark GLB; return a description of what is in it."""
    rng = np.random.default_rng(seed)
    b = _Bin()
    tree = {
        "asset": {"version": "2.0", "generator": "hoconv benchmark copy_vs_gltf_transform", "extras": {"seed": seed}},
        "scene": 0,
        "scenes": [{"name": "bench", "nodes": [0]}],
        "nodes": [{"name": "root", "children": []}],
        "materials": [{"name": f"mat{k}", "pbrMetallicRoughness": {
            "baseColorFactor": [float(x) for x in rng.uniform(0.1, 1, 3)] + [1.0],
            "metallicFactor": float(rng.uniform()), "roughnessFactor": float(rng.uniform())},
            "doubleSided": bool(k % 2)} for k in range(materials)],
        "meshes": [],
    }
    nodes = tree["nodes"]
    for g in range(groups):
        nodes.append({"name": f"group{g}", "children": [], "translation": [float(g), 0.0, 0.0]})
        nodes[0]["children"].append(len(nodes) - 1)
    mesh_nodes = []
    for m in range(meshes):
        pos, nrm, uv, idx = _grid(grid, rng)
        attrs = {"POSITION": b.add(pos, FLOAT, "VEC3", 34962, minmax=True),
                 "NORMAL": b.add(nrm, FLOAT, "VEC3", 34962),
                 "TEXCOORD_0": b.add(uv, FLOAT, "VEC2", 34962)}
        ind = b.add(idx, USHORT if idx.dtype == np.uint16 else UINT, "SCALAR", 34963)
        tree["meshes"].append({"name": f"mesh{m}", "primitives": [
            {"attributes": attrs, "indices": ind, "material": m % materials, "mode": 4}]})
        group = 1 + m % groups
        nodes.append({"name": f"node{m}", "mesh": m, "translation": [0.0, float(m // groups), 0.0],
                      "extras": {"index": m}})
        nodes[group]["children"].append(len(nodes) - 1)
        mesh_nodes.append(len(nodes) - 1)
    # the animation: one shared key-time accessor, T/R/S channels on `animated` nodes
    n_keys = int(round(seconds * fps)) + 1
    times = (np.arange(n_keys, dtype=np.float64) / fps).astype(np.float32)
    t_acc = b.add(times[:, None], FLOAT, "SCALAR", minmax=True)
    samplers, channels = [], []
    targets = (list(range(1, 1 + groups)) + mesh_nodes)[:animated]
    for k, node in enumerate(targets):
        phase = rng.uniform(0, 2 * np.pi)
        tr = np.stack([np.sin(times + phase), np.cos(0.5 * times + phase), 0.1 * times], axis=1).astype(np.float32)
        rot = _quat(rng.standard_normal(3), times * rng.uniform(0.2, 2.0) + phase)
        sc = (1 + 0.2 * np.sin(np.outer(times, [1.0, 1.3, 0.7]) + phase)).astype(np.float32)
        for path_, vals, typ in (("translation", tr, "VEC3"), ("rotation", rot, "VEC4"), ("scale", sc, "VEC3")):
            samplers.append({"input": t_acc, "output": b.add(vals, FLOAT, typ), "interpolation": "LINEAR"})
            channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": path_}})
    tree["animations"] = [{"name": "long_take", "samplers": samplers, "channels": channels}]
    tree["accessors"] = b.accessors
    tree["bufferViews"] = b.views
    payload = b"".join(b.parts)
    payload += b"\0" * (-len(payload) % 4)
    tree["buffers"] = [{"byteLength": len(payload)}]
    js = json.dumps(tree, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    total = 12 + 8 + len(js) + 8 + len(payload)
    with open(path, "wb") as f:
        f.write(struct.pack("<4sII", b"glTF", 2, total))
        f.write(struct.pack("<II", len(js), 0x4E4F534A) + js)
        f.write(struct.pack("<II", len(payload), 0x004E4942))
        f.write(payload)
    return {"bytes": total, "json_bytes": len(js), "bin_bytes": len(payload), "meshes": meshes,
            "vertices_per_mesh": grid * grid, "nodes": len(nodes), "materials": materials,
            "accessors": len(b.accessors), "bufferViews": len(b.views), "animated_nodes": len(targets),
            "channels": len(channels), "keys": n_keys, "seconds": seconds, "fps": fps, "seed": seed}


# ------------------------------------------------------------------------------------------------
# running and measuring
# ------------------------------------------------------------------------------------------------
GNU_TIME = "/usr/bin/time"

_RUSAGE_WRAPPER = r"""
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
rc = subprocess.run(sys.argv[1:], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE).returncode
wall = time.perf_counter() - t0
ru = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"rc": rc, "wall": wall, "maxrss_kb": ru.ru_maxrss}))
"""


def _has_gnu_time() -> bool:
    if not os.access(GNU_TIME, os.X_OK):
        return False
    r = subprocess.run([GNU_TIME, "-v", "true"], capture_output=True, text=True)
    return r.returncode == 0 and "Maximum resident set size" in r.stderr


def run_once(cmd: list[str], use_gnu_time: bool) -> dict:
    """Wall time (measured here, around the whole process) and peak RSS of one run of ``cmd``."""
    if use_gnu_time:
        t0 = time.perf_counter()
        r = subprocess.run([GNU_TIME, "-v", *cmd], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
        wall = time.perf_counter() - t0
        rss = None
        for line in r.stderr.splitlines():
            if "Maximum resident set size" in line:
                rss = int(line.rsplit(":", 1)[1])
        if r.returncode:
            raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-3000:]}")
        return {"wall": wall, "maxrss_kb": rss}
    r = subprocess.run([sys.executable, "-c", _RUSAGE_WRAPPER, *cmd], capture_output=True, text=True)
    if r.returncode:
        raise SystemExit(f"wrapper failed: {r.stderr[-3000:]}")
    res = json.loads(r.stdout)
    if res["rc"]:
        raise SystemExit(f"{' '.join(cmd)} failed ({res['rc']})")
    return res


def bench(name: str, cmd: list[str], out: Path, repeat: int, use_gnu_time: bool) -> dict:
    runs = []
    for _ in range(repeat):
        out.unlink(missing_ok=True)
        runs.append(run_once(cmd, use_gnu_time))
    best = min(runs, key=lambda r: r["wall"])
    return {"tool": name, "command": cmd, "runs_s": [round(r["wall"], 4) for r in runs],
            "best_s": round(best["wall"], 4), "peak_rss_mb": round(max(r["maxrss_kb"] or 0 for r in runs) / 1024, 1),
            "output_bytes": out.stat().st_size}


def find_hoconv() -> str:
    cand = Path(sys.executable).parent / "hoconv"
    if cand.is_file():
        return str(cand)
    exe = shutil.which("hoconv")
    if not exe:
        raise SystemExit("the hoconv console script is not installed (pip install -e '.[test]')")
    return exe


def find_gltf_transform() -> list[str]:
    local = ROOT / "tests" / "js" / "node_modules" / ".bin" / "gltf-transform"
    if local.exists():
        return [str(local)]
    raise SystemExit(f"{local} missing: run 'npm ci --prefix tests/js'")


def profile_copy(src: Path, dst: Path, top: int = 25) -> dict:
    """cProfile of an in-process ``hoconv.copy`` (after a warm-up import)."""
    import hoconv

    hoconv.copy(src, dst)  # warm up plugin manager / imports
    dst.unlink()
    prof = cProfile.Profile()
    t0 = time.perf_counter()
    prof.enable()
    hoconv.copy(src, dst)
    prof.disable()
    total = time.perf_counter() - t0
    s = io.StringIO()
    st = pstats.Stats(prof, stream=s).sort_stats("cumulative")
    st.print_stats(top)
    rows = []
    for (file, line, func), (cc, nc, tt, ct, _) in sorted(st.stats.items(), key=lambda kv: -kv[1][2])[:top]:
        rows.append({"function": f"{Path(file).name}:{line}({func})", "calls": nc, "tottime_s": round(tt, 4),
                     "cumtime_s": round(ct, 4)})
    return {"in_process_s": round(total, 4), "by_tottime": rows, "text": s.getvalue()}


def startup_time(cmd: list[str], repeat: int, use_gnu_time: bool) -> dict:
    """Best wall time and peak RSS of a small command (start-up cost / baseline memory)."""
    runs = [run_once(cmd, use_gnu_time) for _ in range(repeat)]
    return {"best_s": round(min(r["wall"] for r in runs), 4),
            "peak_rss_mb": round(max(r["maxrss_kb"] or 0 for r in runs) / 1024, 1)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--meshes", type=int, default=400)
    ap.add_argument("--grid", type=int, default=36, help="grid size per mesh (vertices = grid^2)")
    ap.add_argument("--animated", type=int, default=200, help="nodes with T/R/S channels")
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--fps", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=20240611)
    ap.add_argument("--repeat", type=int, default=3, help="runs per tool (best is reported)")
    ap.add_argument("--profile", action="store_true", help="also cProfile an in-process hoconv copy")
    ap.add_argument("--workdir", type=Path, default=None,
                    help="where the big files go (default: a temp dir under benchmarks/results/, removed after)")
    ap.add_argument("--keep", action="store_true", help="keep the generated files")
    ap.add_argument("--json", type=Path, default=RESULTS / "copy_vs_gltf_transform.json")
    args = ap.parse_args(argv)

    RESULTS.mkdir(parents=True, exist_ok=True)
    work = args.workdir or Path(tempfile.mkdtemp(prefix="run-", suffix=".tmp", dir=RESULTS))
    work.mkdir(parents=True, exist_ok=True)
    try:
        big, out1, out2 = work / "big.glb", work / "out.glb", work / "out2.glb"
        t0 = time.perf_counter()
        asset = make_asset(big, meshes=args.meshes, grid=args.grid, animated=args.animated,
                           seconds=args.seconds, fps=args.fps, seed=args.seed)
        asset["generate_s"] = round(time.perf_counter() - t0, 2)
        print(f"generated {big} ({asset['bytes'] / 1e6:.1f} MB: {asset['meshes']} meshes x "
              f"{asset['vertices_per_mesh']} vertices, {asset['channels']} channels x {asset['keys']} keys) "
              f"in {asset['generate_s']} s", flush=True)

        gnu = _has_gnu_time()
        hoconv_cmd = [find_hoconv(), "copy", "-q", str(big), str(out1)]
        gt_cmd = [*find_gltf_transform(), "copy", str(big), str(out2)]
        results = []
        for name, cmd, out in (("hoconv", hoconv_cmd, out1), ("gltf-transform", gt_cmd, out2)):
            print(f"timing {name} ({args.repeat} runs) ...", flush=True)
            results.append(bench(name, cmd, out, args.repeat, gnu))

        t0 = time.perf_counter()
        problems = lossless.compare(big, out1)
        check_s = time.perf_counter() - t0
        gt_problems = lossless.compare(big, out2)

        ho, gt = results
        tiny = ROOT / "tests" / "data" / "khronos" / "BoxAnimated.glb"
        startup = {}
        if tiny.is_file():
            startup = {
                "hoconv --version": startup_time([find_hoconv(), "--version"], args.repeat, gnu),
                "hoconv copy BoxAnimated.glb": startup_time(
                    [find_hoconv(), "copy", "-q", str(tiny), str(work / "t.glb")], args.repeat, gnu),
                "gltf-transform copy BoxAnimated.glb": startup_time(
                    [*find_gltf_transform(), "copy", str(tiny), str(work / "t2.glb")], args.repeat, gnu),
            }
        report = {
            "asset": asset,
            "measure": "wall time of the whole process incl. start-up, best of %d; peak RSS via %s"
                       % (args.repeat, "/usr/bin/time -v" if gnu else "getrusage(RUSAGE_CHILDREN)"),
            "results": results,
            "ratio_hoconv_over_gltf_transform": round(ho["best_s"] / gt["best_s"], 3),
            "rss_ratio_hoconv_over_gltf_transform": round(ho["peak_rss_mb"] / gt["peak_rss_mb"], 3) if gt["peak_rss_mb"] else None,
            "startup_s": startup,
            "hoconv_lossless": not problems,
            "hoconv_lossless_problems": problems[:20],
            "lossless_check_s": round(check_s, 2),
            "gltf_transform_lossless_problems": len(gt_problems),
            "gltf_transform_lossless_first": gt_problems[:5],
            "machine": {"python": platform.python_version(), "platform": platform.platform(),
                        "cpus": os.cpu_count(),
                        "node": subprocess.run(["node", "--version"], capture_output=True, text=True).stdout.strip()},
        }
        if args.profile:
            print("profiling an in-process hoconv copy ...", flush=True)
            prof = profile_copy(big, work / "prof.glb")
            report["profile"] = {k: v for k, v in prof.items() if k != "text"}

        print()
        print(f"{'tool':<16}{'best s':>9}{'runs s':>26}{'peak RSS MB':>13}{'out MB':>9}")
        for r in results:
            runs = " ".join(f"{x:.2f}" for x in r["runs_s"])
            print(f"{r['tool']:<16}{r['best_s']:>9.3f}{runs:>26}{r['peak_rss_mb']:>13.1f}{r['output_bytes'] / 1e6:>9.1f}")
        print(f"input {asset['bytes'] / 1e6:.1f} MB; hoconv / gltf-transform time ratio "
              f"{report['ratio_hoconv_over_gltf_transform']:.2f}, peak RSS ratio {report['rss_ratio_hoconv_over_gltf_transform']}")
        for k, v in startup.items():
            print(f"  small run  {k:<38} {v['best_s']:.3f} s, peak RSS {v['peak_rss_mb']:.1f} MB")
        print(f"hoconv output lossless: {report['hoconv_lossless']} (check {report['lossless_check_s']} s); "
              f"gltf-transform output: {len(gt_problems)} layout/tree differences (it re-packs)")
        if args.profile:
            print(f"\nin-process hoconv copy: {report['profile']['in_process_s']} s; top by own time:")
            for row in report["profile"]["by_tottime"][:12]:
                print(f"  {row['tottime_s']:>8.3f} s  {row['calls']:>8}  {row['function']}")
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(report, indent=2) + "\n")
        print(f"\nwrote {args.json}")
        return 0 if not problems else 1
    finally:
        if not args.keep and args.workdir is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
