#!/usr/bin/env python
"""Benchmark (issue 6): ``hoconv IN OUT`` of one example in every format pairing, against the glTF path.

The inputs are authored from ``examples/<example>.glb``: a Y-up metre ``.usda`` and a Z-up
centimetre ``.usdc`` (:mod:`hoconv_plugins.usd.from_gltf`) and an ``.fbx`` (``hoconv copy``, through
Blender). Each conversion runs once as a subprocess with the bundled package: wall time including
start-up. Shares reported per row:

* ``startup_share``: ``hoconv --version`` (the interpreter and the CLI) over the wall time;
* ``blender_share``: the Blender start-up (a subprocess that imports bpy and loads factory
  settings, the fixed cost of each Blender call) times the number of Blender calls the row makes
  (FBX in: one import; FBX out: one export) over the wall time.

``joints_vs_glb_mm`` is the largest distance of the output's hand joints from the glTF path's.
Prints a table and writes ``benchmarks/results/format_convert.json``.

    python benchmarks/format_convert.py [--example phone_dial] [--no-fbx]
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

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"


def hoconv_cmd() -> list[str]:
    exe = Path(sys.executable).parent / "hoconv"
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "hoconv"]


def run(cmd, cwd=None, env=None) -> tuple[float, subprocess.CompletedProcess]:
    t = time.perf_counter()
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=cwd, env=env)
    return time.perf_counter() - t, r


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--example", default="phone_dial")
    ap.add_argument("--no-fbx", action="store_true", help="skip the FBX rows (no Blender)")
    ap.add_argument("--out", default=str(RESULTS / "format_convert.json"))
    args = ap.parse_args(argv)

    from hoconv import api
    from hoconv.hand import JOINTS
    from hoconv_plugins.usd.from_gltf import write_from_gltf

    src = ROOT / "examples" / f"{args.example}.glb"
    hc = hoconv_cmd()
    startup = min(run([*hc, "--version"])[0] for _ in range(3))
    blender_start, blender_version = None, None
    if not args.no_fbx:
        from hoconv_plugins.fbx_blender import blender as bl

        b = bl.ensure_blender()
        blender_version = bl.run_script("noop", {}, what="starting", blender=b)["blender"]
        with tempfile.TemporaryDirectory() as d:
            bare = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON")}
            cmd = b.command(bl.BSCRIPTS / "noop.py", json.dumps({"result": str(Path(d) / "noop.json")}))
            blender_start = min(run(cmd, cwd=d, env=bare)[0] for _ in range(2))
    rows = []
    with tempfile.TemporaryDirectory(prefix="hoconv-bench-formats-") as d:
        d = Path(d)
        t = time.perf_counter()
        inputs = {"glb": src,
                  "usda": write_from_gltf(src, d / "in.usda"),
                  "usdc (Z-up, cm)": write_from_gltf(src, d / "in_cm_z.usdc", meters_per_unit=0.01, up_axis="Z",
                                                     time_codes_per_second=30.0)}
        if not args.no_fbx:
            dt, r = run([*hc, "copy", str(src), str(d / "in.fbx")])
            if r.returncode:
                raise SystemExit(f"authoring the FBX input failed: {r.stderr.strip()}")
            inputs["fbx"] = d / "in.fbx"
        authoring = time.perf_counter() - t
        pairs = [("glb", ".glb"), ("usda", ".usda"), ("usdc (Z-up, cm)", ".usdc"), ("usda", ".glb"), ("glb", ".usda")]
        if not args.no_fbx:
            pairs += [("fbx", ".fbx"), ("glb", ".fbx"), ("fbx", ".glb"), ("usda", ".fbx"), ("fbx", ".usda")]
        for k, (label, ext) in enumerate(pairs):
            out = d / f"out{k}{ext}"
            dt, r = run([*hc, "-q", str(inputs[label]), str(out)])
            calls = (label == "fbx") + (ext == ".fbx")
            row = {"input": label, "output": ext, "exit": r.returncode, "wall_s": round(dt, 3),
                   "startup_share": round(startup / dt, 3), "blender_calls": calls,
                   "blender_share": round(calls * blender_start / dt, 3) if calls and blender_start else 0.0,
                   "_out": out}
            if r.returncode:
                row["message"] = (r.stderr.strip().splitlines() or [""])[-1][:300]
            rows.append(row)
        ref = rows[0]["_out"]
        if ref.exists():
            a = api.read(ref)
            hand = a.summary()["hoconv"]["hands"][0]
            names = [f"{hand['side']}_{j}" for j in JOINTS]
            ts = np.linspace(*a.time_range(hand["animation"]), 400)
            want = a.sample_world(names, ts, hand["animation"])[..., :3, 3]
            for row in rows[1:]:
                if row["_out"].exists():
                    got = api.read(row["_out"]).sample_world(names, ts)[..., :3, 3]
                    row["joints_vs_glb_mm"] = round(float(1000 * np.linalg.norm(got - want, axis=-1).max()), 4)
    for row in rows:
        row.pop("_out")
    glb = rows[0]["wall_s"] if rows[0]["exit"] == 0 else None
    print(f"hoconv IN OUT, {src.name}, one run each; start-up (hoconv --version) {startup:.3f} s"
          + (f", Blender start-up {blender_start:.2f} s per call" if blender_start else "")
          + f"; authoring the inputs {authoring:.1f} s")
    print(f"  {'in -> out':<24} {'wall':>7}  {'vs glb':>7}  {'start-up':>8}  {'Blender':>7}  joints vs glb")
    for r in rows:
        name = f"{r['input']} -> {r['output']}"
        if r["exit"]:
            print(f"  {name:<24} exit {r['exit']}: {r.get('message', '')}")
            continue
        vs = f"{r['wall_s'] / glb:.2f}x" if glb else "-"
        diff = f"{r['joints_vs_glb_mm']:.4f} mm" if "joints_vs_glb_mm" in r else "-"
        print(f"  {name:<24} {r['wall_s']:>6.2f}s  {vs:>7}  {r['startup_share']:>8.0%}  {r['blender_share']:>7.0%}  {diff}")
    res = {"benchmark": "format_convert", "example": src.name, "startup_s": round(startup, 4),
           "blender": {"version": blender_version, "startup_s_per_call": round(blender_start, 3) if blender_start else None},
           "authoring_s": round(authoring, 2),
           "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "platform": platform.platform()},
           "rows": rows}
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
