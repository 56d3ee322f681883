#!/usr/bin/env python
"""Benchmark: ``hoconv IN OUT`` (the conversion) of the phone example as glTF and as USD.

The USD inputs are authored from examples/phone_dial.glb with
:mod:`hoconv_plugins.usd.from_gltf` (Y-up metres .usda, and Z-up centimetres .usdc, which read
back with the same world transforms within 1e-6 m). Each conversion runs once as a subprocess
(wall time including start-up); the start-up share is ``hoconv --version``. When synthesis
refuses USD input the row says why (exit 2 message) instead of a time. When both USD and glTF
outputs exist, the largest difference of the hand's joint world positions against the glTF
output is reported (mm).

Prints a table and writes benchmarks/results/usd_convert.json.

    python benchmarks/usd_convert.py [--package FILE]
"""
from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
EXAMPLE = ROOT / "examples" / "phone_dial.glb"
ORACLE = ROOT / "tests" / "data" / "synthesis" / "phone_oracle.hopkg"


def main(argv=None) -> int:
    from hoconv import api
    from hoconv.hand import JOINTS
    from hoconv_plugins.usd.from_gltf import write_from_gltf

    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from usd_rom import hoconv_exe, wall

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--package", default=str(ORACLE) if ORACLE.is_file() else None,
                    help="object package (default: the phone oracle test package, if present)")
    args = ap.parse_args(argv)
    exe = hoconv_exe()
    startup, _ = wall([exe, "--version"], 3)
    pkg = ["--package", args.package] if args.package else []
    rows = []
    with tempfile.TemporaryDirectory() as d:
        d = Path(d)
        inputs = [("glb", EXAMPLE, d / "out.glb")]
        t = time.perf_counter()
        write_from_gltf(EXAMPLE, d / "phone_dial.usda")
        write_from_gltf(EXAMPLE, d / "phone_dial_cm_z.usdc", meters_per_unit=0.01, up_axis="Z")
        authoring = time.perf_counter() - t
        inputs += [("usda (Y-up, m)", d / "phone_dial.usda", d / "out.usda"),
                   ("usdc (Z-up, cm)", d / "phone_dial_cm_z.usdc", d / "out.usdc")]
        for label, src, dst in inputs:
            t = time.perf_counter()
            r = subprocess.run([exe, "-q", str(src), str(dst), *pkg], capture_output=True, text=True)
            dt = time.perf_counter() - t
            row = {"input": label, "file": src.name, "exit": r.returncode, "wall_s": round(dt, 3),
                   "startup_share": round(startup / dt, 3) if dt > 0 else None}
            if r.returncode != 0:
                row["message"] = r.stderr.strip().splitlines()[-1] if r.stderr.strip() else ""
            rows.append(row)
        ref = d / "out.glb"
        if ref.exists():
            names = [f"right_{j}" for j in JOINTS]
            a = api.read(ref)
            ts = np.linspace(*a.time_range(), 400)
            A = a.sample_world(names, ts)[..., :3, 3]
            for row, (_, _, dst) in zip(rows, inputs):
                if dst.exists() and dst != ref:
                    B = api.read(dst).sample_world(names, ts)[..., :3, 3]
                    row["joint_diff_vs_glb_mm"] = round(float(1000 * np.abs(A - B).max()), 4)
    glb = rows[0]["wall_s"] if rows[0]["exit"] == 0 else None
    print(f"hoconv IN OUT, phone example, one run each (start-up = hoconv --version {startup:.3f} s; "
          f"authoring the USD inputs {authoring:.2f} s)")
    for r in rows:
        if r["exit"] == 0:
            vs = f"{r['wall_s'] / glb:.2f}x glb" if glb else ""
            diff = f", joints vs glb {r['joint_diff_vs_glb_mm']} mm" if "joint_diff_vs_glb_mm" in r else ""
            print(f"  {r['input']:<17} {r['wall_s']:>7.2f} s  {vs:<10} start-up {r['startup_share']:.0%}{diff}")
        else:
            print(f"  {r['input']:<17} exit {r['exit']}: {r.get('message', '')}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    out = {"example": EXAMPLE.name, "package": Path(args.package).name if args.package else None,
           "startup_s": round(startup, 4), "python": sys.version.split()[0], "platform": platform.platform(),
           "rows": rows}
    (RESULTS / "usd_convert.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {RESULTS / 'usd_convert.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
