"""Structured-light simulator speed and memory (issue 3).

    python benchmarks/simulate_fps.py [--frames 1000]

Measures, at 640x480 with projector shadows, lateral/axial noise, mixed pixels and colour:
  * render fps: ray casting + depth + colour for pre-posed frames of each demo (no IK, no files)
  * record fps: the whole recorder (demo IK + render + PNG writing) for each demo
  * peak memory (ru_maxrss) of recording ``--frames`` frames, with and without writing PNGs,
    each in a fresh subprocess.
Prints a table and writes benchmarks/results/simulate_fps.json.
"""
from __future__ import annotations

import argparse
import json
import platform
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

RESULTS = Path(__file__).resolve().parent / "results" / "simulate_fps.json"


def render_fps(object_id, demo, n=30):
    from hoconv_plugins.structured_light import demos
    from hoconv_plugins.structured_light.recorder import SceneBuilder
    from hoconv_plugins.structured_light.sensor import StructuredLightSensor, sensor_params
    d = demos.get_demo(object_id, demo, 0)
    idx = np.linspace(0, d.n_frames - 1, min(n, d.n_frames)).round().astype(int)
    frames = [d.frame(int(i)) for i in idx]
    builder = SceneBuilder(d)
    sensor = StructuredLightSensor(sensor_params("default", **d.sensor_view))   # as recorded
    scenes = [builder.meshes(f)[0] for f in frames]
    sensor.render(scenes[0], np.random.default_rng(0))
    t = time.perf_counter()
    reps = 0
    while time.perf_counter() - t < 3.0:
        for k, s in enumerate(scenes):
            sensor.render(s, np.random.default_rng(k))
            reps += 1
    dt = time.perf_counter() - t
    t2 = time.perf_counter()
    for f in frames[:10]:
        builder.meshes(f)
    pose_ms = (time.perf_counter() - t2) / 10 * 1e3
    return reps / dt, pose_ms


def record_fps(object_id, demo, n):
    from hoconv_plugins.structured_light.recorder import record
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        info = record(object_id, demo, Path(tmp) / "cap", frames=n, progress=False)
        return info["frames"] / (time.perf_counter() - t)


def _child(frames, write):
    from hoconv_plugins.structured_light.recorder import record
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        record("pestle", "hold", Path(tmp) / "cap", frames=frames, write_images=write, progress=False)
        dt = time.perf_counter() - t
    print(json.dumps({"maxrss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "fps": frames / dt}))


def memory(frames, write):
    out = subprocess.run([sys.executable, __file__, "--child", str(frames), "1" if write else "0"],
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--child", nargs=2, type=int)
    a = ap.parse_args()
    if a.child:
        return _child(a.child[0], bool(a.child[1]))
    rows = []
    for oid, demo, n in (("phone", "open-dial-close", 60), ("camera", "zoom-out-in", 60),
                         ("cup", "grasp-lift-release", 60), ("pestle", "hold", 60)):
        rfps, pose_ms = render_fps(oid, demo)
        rows.append({"object": oid, "demo": demo, "render_fps": round(rfps, 1), "scene_pose_ms": round(pose_ms, 2),
                     "record_fps": round(record_fps(oid, demo, n), 1), "record_frames": n})
    mem = {"frames": a.frames, "with_png": memory(a.frames, True), "without_png": memory(a.frames, False),
           "short_run_with_png": memory(50, True)}
    res = {"machine": {"cpus": __import__("os").cpu_count(), "python": platform.python_version()},
           "resolution": [640, 480], "shadows": True, "rows": rows, "memory": mem}
    print(f"{'object':<8} {'demo':<20} {'render fps':>10} {'record fps':>10} {'pose ms':>8}")
    for r in rows:
        print(f"{r['object']:<8} {r['demo']:<20} {r['render_fps']:>10} {r['record_fps']:>10} {r['scene_pose_ms']:>8}")
    print(f"peak RSS, {a.frames} frames: with PNGs {mem['with_png']['maxrss_mb']:.0f} MB "
          f"({mem['with_png']['fps']:.1f} fps), without {mem['without_png']['maxrss_mb']:.0f} MB "
          f"({mem['without_png']['fps']:.1f} fps); 50 frames with PNGs {mem['short_run_with_png']['maxrss_mb']:.0f} MB")
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
