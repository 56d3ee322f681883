#!/usr/bin/env python
"""Benchmark: FBX output through Blender against the glTF path.

Times (wall clock of the whole ``hoconv`` process, start-up included):

* ``hoconv rig rom adult_right out.glb`` and ``... out.fbx``;
* the phone and pestle examples: ``hoconv examples/X.glb out.{glb,fbx}`` and, FBX in and out,
  ``hoconv X.fbx out.fbx`` (convert; recorded as skipped with its message when synthesis cannot run,
  e.g. no trained package), and for the phone the format legs without synthesis: ``hoconv copy phone_dial.glb phone.fbx`` / ``.glb`` and reading the FBX
  back, ``hoconv copy phone.fbx phone.glb``;
* Blender's start-up: a bare ``import bpy`` subprocess, and bpy + ``read_factory_settings`` (what
  every hoconv Blender run pays first); its share of each FBX command is reported;
* the steps inside the Blender run of the rom FBX write (glTF import, FBX export), in process;
* accuracy: the rom FBX re-imported into Blender and read back by hoconv, every frame, against the
  rig's forward kinematics (joint positions, mm; joint frames, max matrix entry difference).

Prints a table and writes benchmarks/results/fbx_rom.json. Blender is installed into the private
venv first if needed (not timed).

    python benchmarks/fbx_rom.py              # one run each
    python benchmarks/fbx_rom.py --repeat 3   # best of 3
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

ROOT = Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results"
RIG = "adult_right"


def hoconv_cmd() -> list[str]:
    exe = Path(sys.executable).parent / "hoconv"
    return [str(exe)] if exe.is_file() else [sys.executable, "-m", "hoconv"]


def timed(cmd: list[str], repeat: int, cwd: Path, env=None) -> dict:
    runs, last = [], None
    for _ in range(repeat):
        t = time.perf_counter()
        last = subprocess.run(cmd, cwd=cwd, capture_output=True, text=True, env=env)
        runs.append(time.perf_counter() - t)
    out = {"command": [Path(cmd[0]).name, *cmd[1:]], "seconds": min(runs), "runs": runs,
           "exit": last.returncode}
    if last.returncode != 0:
        out["message"] = (last.stderr.strip().splitlines() or [""])[-1][:300]
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=1, help="runs per command (best is reported)")
    ap.add_argument("--out", default=str(RESULTS / "fbx_rom.json"))
    args = ap.parse_args(argv)

    from hoconv_plugins.fbx_blender import blender as bl

    t = time.perf_counter()
    b = bl.ensure_blender()
    setup_s = time.perf_counter() - t
    version = bl.run_script("noop", {}, what="starting", blender=b)["blender"]
    hc = hoconv_cmd()
    rows: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="hoconv-bench-fbx-") as tmp:
        tmp = Path(tmp)
        env = dict(os.environ)
        bare_env = {k: v for k, v in env.items() if not k.startswith("PYTHON")}
        if b.kind == "python":
            rows["bpy import (bare)"] = timed([b.exe, "-s", "-c", "import bpy"], args.repeat, tmp, bare_env)
        rows["bpy start-up (import + factory settings)"] = timed(
            b.command(bl.BSCRIPTS / "noop.py", json.dumps({"result": str(tmp / "noop.json")})), args.repeat, tmp,
            bare_env)
        rows["rig rom -> .glb"] = timed(hc + ["rig", "rom", RIG, "rom.glb"], args.repeat, tmp)
        rows["rig rom -> .fbx"] = timed(hc + ["rig", "rom", RIG, "rom.fbx"], args.repeat, tmp)
        for ex in ("phone_dial", "pestle_crush"):
            src = ROOT / "examples" / f"{ex}.glb"
            short = ex.split("_")[0]
            rows[f"convert {short} .glb -> .glb"] = timed(hc + [str(src), f"{short}_out.glb"], args.repeat, tmp)
            rows[f"convert {short} .glb -> .fbx"] = timed(hc + [str(src), f"{short}_out.fbx"], args.repeat, tmp)
            if rows[f"convert {short} .glb -> .glb"]["exit"] == 0:
                subprocess.run(hc + ["copy", str(src), f"{short}_in.fbx"], cwd=tmp, check=True, capture_output=True)
                rows[f"convert {short} .fbx -> .fbx"] = timed(hc + [f"{short}_in.fbx", f"{short}_rt.fbx"],
                                                             args.repeat, tmp)
        phone = ROOT / "examples" / "phone_dial.glb"
        rows["copy phone .glb -> .glb"] = timed(hc + ["copy", str(phone), "phone.glb"], args.repeat, tmp)
        rows["copy phone .glb -> .fbx"] = timed(hc + ["copy", str(phone), "phone.fbx"], args.repeat, tmp)
        if (tmp / "phone.fbx").is_file():
            rows["copy phone .fbx -> .glb (FBX read)"] = timed(hc + ["copy", "phone.fbx", "phone_back.glb"],
                                                               args.repeat, tmp)
        sizes = {p.name: p.stat().st_size for p in tmp.iterdir() if p.suffix in (".glb", ".fbx")}

        # accuracy: the rom FBX re-imported into Blender, and read back by hoconv, against the rig's FK
        import numpy as np

        from hoconv import api
        from hoconv.hand import JOINTS
        from hoconv.rig import load_rig
        from hoconv.rom import rom_motion

        rig = load_rig(RIG)
        motion, _ = rom_motion(rig)
        want = rig.world(motion.wrist, motion.rotations)
        rep = bl.run_script("report_fbx", {"input": str(tmp / "rom.fbx"), "times": [float(t) for t in motion.times]},
                            what="re-importing the FBX", blender=b)
        arm = rep["armatures"][0]["name"]
        got = np.array([rep["samples"]["bones"][arm][f"{rig.side}_{j}"] for j in JOINTS]).transpose(1, 0, 2)
        got_r = np.array([rep["samples"]["bone_matrices"][arm][f"{rig.side}_{j}"] for j in JOINTS])
        back = api.read(tmp / "rom.fbx").sample_world(rig.node_names, motion.times).transpose(1, 0, 2, 3)
        accuracy = {
            "frames": len(motion.times), "joints": 26,
            "blender_reimport_max_position_error_mm": float(np.linalg.norm(got - want[..., :3, 3], axis=-1).max() * 1e3),
            "blender_reimport_max_rotation_entry_error": float(np.abs(got_r.transpose(1, 0, 2, 3)[..., :3, :3]
                                                                      - want[..., :3, :3]).max()),
            "hoconv_readback_max_position_error_mm": float(np.linalg.norm(back[..., :3, 3] - want[..., :3, 3],
                                                                          axis=-1).max() * 1e3),
            "hoconv_readback_max_rotation_entry_error": float(np.abs(back[..., :3, :3] - want[..., :3, :3]).max()),
        }

        # inside one Blender run of the rom FBX write
        from hoconv_plugins.fbx_blender import fbxio

        asset = api.new_asset("gltf").with_hand(rig, motion, animation=f"{RIG}_rom")
        t = time.perf_counter()
        info = fbxio.write_fbx(asset, tmp / "inproc.fbx")
        inproc = {"seconds": time.perf_counter() - t, "blender_steps": info.get("timings", {})}

    startup = rows["bpy start-up (import + factory settings)"]["seconds"]
    blender_runs = {"rig rom -> .fbx": 1, "convert phone .glb -> .fbx": 1, "convert pestle .glb -> .fbx": 1,
                    "convert phone .fbx -> .fbx": 2, "convert pestle .fbx -> .fbx": 2,
                    "copy phone .glb -> .fbx": 1, "copy phone .fbx -> .glb (FBX read)": 1}
    for name, n in blender_runs.items():
        r = rows.get(name)
        if r and r["exit"] == 0:
            r["blender_runs"] = n
            r["blender_startup_share"] = min(n * startup / r["seconds"], 1.0)
    for fbx, glb in (("rig rom -> .fbx", "rig rom -> .glb"),
                     ("convert phone .glb -> .fbx", "convert phone .glb -> .glb"),
                     ("convert phone .fbx -> .fbx", "convert phone .glb -> .glb"),
                     ("convert pestle .glb -> .fbx", "convert pestle .glb -> .glb"),
                     ("convert pestle .fbx -> .fbx", "convert pestle .glb -> .glb"),
                     ("copy phone .glb -> .fbx", "copy phone .glb -> .glb")):
        if fbx in rows and glb in rows and rows[fbx]["exit"] == 0 and rows[glb]["exit"] == 0:
            rows[fbx]["vs_glb"] = rows[fbx]["seconds"] / rows[glb]["seconds"]

    print(f"Blender {version} ({b.kind}: {b.exe}); best of {args.repeat}")
    print(f"{'command':<42} {'wall s':>8} {'x glb':>7} {'Blender start-up':>17}")
    for name, r in rows.items():
        if r["exit"] != 0:
            print(f"{name:<42} {'skipped':>8}  ({r.get('message', '')[:90]})")
            continue
        share = r.get("blender_startup_share")
        vs = f"{r['vs_glb']:.1f}" if "vs_glb" in r else ""
        print(f"{name:<42} {r['seconds']:>8.2f} {vs:>7} "
              f"{'' if share is None else f'{share * 100:.0f} %':>17}")
    steps = ", ".join(f"{k} {v:.2f} s" for k, v in inproc["blender_steps"].items())
    print(f"in-process rom FBX write {inproc['seconds']:.2f} s; inside Blender: {steps}")
    print(f"joint error after the FBX round trip ({accuracy['frames']} frames x 26 joints): Blender re-import "
          f"{accuracy['blender_reimport_max_position_error_mm']:.5f} mm, hoconv read-back "
          f"{accuracy['hoconv_readback_max_position_error_mm']:.5f} mm (max)")

    result = {
        "benchmark": "fbx_rom",
        "measure": f"wall time of the whole process incl. start-up, best of {args.repeat}",
        "blender": {"version": version, "kind": b.kind, "exe": b.exe, "source": b.source,
                    "ensure_blender_s": setup_s},
        "machine": {"python": platform.python_version(), "platform": platform.platform(),
                    "cpus": os.cpu_count(), "loadavg_at_end": list(os.getloadavg())},
        "results": rows, "inprocess_rom_fbx_write": inproc, "accuracy": accuracy, "output_bytes": sizes,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = out.with_suffix(".json.tmp")
    tmp_out.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(tmp_out, out)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
