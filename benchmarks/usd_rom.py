#!/usr/bin/env python
"""Benchmark: ``hoconv rig rom RIG out.{usda,usdc,usdz,glb}`` as subprocesses (wall time including
interpreter and plugin start-up, best of N), plus the start-up share (``hoconv --version`` and
``hoconv plugins``), the output size, and for USD outputs the in-process time of UsdValidation
(all validators) and the UsdSkel skinning check against ``rig.world`` / ``rig.skin``.

Prints a table and writes benchmarks/results/usd_rom.json.

    python benchmarks/usd_rom.py                 # adult_right, best of 3
    python benchmarks/usd_rom.py --rig small_right --repeat 1
"""
from __future__ import annotations

import argparse
import json
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
sys.path.insert(0, str(ROOT / "tests"))


def hoconv_exe() -> str:
    cand = Path(sys.executable).parent / "hoconv"
    return str(cand) if cand.is_file() else (shutil.which("hoconv") or "hoconv")


def wall(cmd: list[str], repeat: int) -> tuple[float, list[float]]:
    runs = []
    for _ in range(repeat):
        t = time.perf_counter()
        r = subprocess.run(cmd, capture_output=True, text=True)
        runs.append(time.perf_counter() - t)
        if r.returncode != 0:
            raise SystemExit(f"{' '.join(cmd)} failed ({r.returncode}): {r.stderr.strip()}")
    return min(runs), runs


def check_usd(path: Path, rig_name: str) -> dict:
    from pxr import Usd, UsdValidation

    from hoconv import api
    from hoconv.rom import rom_motion
    from test_usd import skinning_errors  # the test suite's UsdSkel check

    t = time.perf_counter()
    stage = Usd.Stage.Open(str(path))
    ctx = UsdValidation.ValidationContext(UsdValidation.ValidationRegistry().GetOrLoadAllValidators())
    errors = [e for e in ctx.Validate(stage) if e.GetType() == UsdValidation.ValidationErrorType.Error]
    t_val = time.perf_counter() - t
    rig = api.load_rig(rig_name)
    motion, _ = rom_motion(rig)
    t = time.perf_counter()
    joint_err, skin_err = skinning_errors(stage, rig, motion)
    t_skin = time.perf_counter() - t
    return {"validation_errors": len(errors), "validate_s": round(t_val, 4),
            "joint_err_mm": joint_err * 1000, "skin_err_mm": skin_err * 1000,
            "skinning_check_s": round(t_skin, 4), "frames_checked": len(motion.times)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rig", default="adult_right")
    ap.add_argument("--repeat", type=int, default=5)
    args = ap.parse_args(argv)
    exe = hoconv_exe()
    out = {"rig": args.rig, "repeat": args.repeat, "python": sys.version.split()[0],
           "platform": platform.platform(), "rows": []}
    startup, _ = wall([exe, "--version"], args.repeat)
    plugins, _ = wall([exe, "plugins"], args.repeat)
    pxr_import, _ = wall([sys.executable, "-c", "from pxr import Usd, UsdGeom, UsdSkel, UsdShade, UsdUtils, Sdf, Vt"],
                         args.repeat)
    bare, _ = wall([sys.executable, "-c", "pass"], args.repeat)
    out["startup_s"] = {"version": round(startup, 4), "plugins": round(plugins, 4),
                        "pxr_import": round(pxr_import - bare, 4), "python": round(bare, 4)}
    with tempfile.TemporaryDirectory() as d:
        for ext in (".glb", ".usda", ".usdc", ".usdz"):
            f = Path(d) / f"rom{ext}"
            best, runs = wall([exe, "-q", "rig", "rom", args.rig, str(f)], args.repeat)
            row = {"format": ext, "wall_s": round(best, 4), "runs_s": [round(r, 4) for r in runs],
                   "startup_share": round(startup / best, 3), "bytes": f.stat().st_size}
            if ext != ".glb":
                row.update(check_usd(f, args.rig))
            out["rows"].append(row)
    glb = out["rows"][0]["wall_s"]
    for r in out["rows"]:
        r["vs_glb"] = round(r["wall_s"] / glb, 3)
    print(f"hoconv rig rom {args.rig} OUT  (best of {args.repeat}; start-up = hoconv --version {startup:.3f} s; "
          f"hoconv plugins {plugins:.3f} s; importing pxr {pxr_import - bare:.3f} s)")
    print(f"{'format':<7} {'wall s':>7} {'x glb':>6} {'start-up':>8} {'bytes':>10} {'val err':>7} "
          f"{'joint mm':>9} {'skin mm':>9}")
    for r in out["rows"]:
        extra = (f"{r['validation_errors']:>7} {r['joint_err_mm']:>9.2e} {r['skin_err_mm']:>9.2e}"
                 if "validation_errors" in r else f"{'-':>7} {'-':>9} {'-':>9}")
        print(f"{r['format']:<7} {r['wall_s']:>7.3f} {r['vs_glb']:>6.2f} {r['startup_share']:>8.0%} "
              f"{r['bytes']:>10} {extra}")
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / "usd_rom.json").write_text(json.dumps(out, indent=1) + "\n")
    print(f"wrote {RESULTS / 'usd_rom.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
