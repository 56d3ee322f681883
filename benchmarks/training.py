"""Training quality and speed (issue 4): simulate the four bundled demonstrations, train, evaluate.

    python benchmarks/training.py [--captures DIR] [--noise default high] [--seed 0]

For each demonstration and noise level: simulate (cached in --captures, default build/captures),
``hoconv train`` (timed, with each stage's share) and ``hoconv evaluate-training`` against the
ground truth. Prints a table and writes benchmarks/results/training.json. Targets (default
noise): tracking mean <= 10 mm and no frame > 30 mm; object pose <= 3 mm and <= 2 deg mean; every
transition found, none spurious, midpoints within +-2 frames; hand interval offsets within +-3
frames; train >= 5 frames/s on the 300-frame capture (phone).
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "training.json"
DEMOS = (("phone", "open-dial-close"), ("camera", "zoom-out-in"), ("cup", "grasp-lift-release"), ("pestle", "hold"))


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--captures", default=str(ROOT / "build" / "captures"))
    ap.add_argument("--noise", nargs="+", default=["default", "high"])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--objects", nargs="+", default=[d[0] for d in DEMOS])
    args = ap.parse_args(argv)
    from hoconv import api
    from hoconv_plugins.capture_ingest.evaluate import evaluate
    from hoconv_plugins.capture_ingest.train import run
    from hoconv import package
    rows = []
    for noise in args.noise:
        for obj, demo in DEMOS:
            if obj not in args.objects or (noise != "default" and obj == "pestle"):
                continue
            cap = Path(args.captures) / f"{obj}-{demo}-{noise}-s{args.seed}"
            if not (cap / "capture.json").is_file():
                cap.parent.mkdir(parents=True, exist_ok=True)
                api.simulate(obj, demo, cap, seed=args.seed, noise=noise, force=True, progress=False)
            t = time.perf_counter()
            pkg, rep = run(cap, progress=False)
            secs = time.perf_counter() - t
            out = Path(args.captures) / f"{cap.name}.hopkg"
            package.save(pkg, out)
            ev = evaluate(cap, out)
            ev.pop("per_frame_tracking_mm", None)
            row = {"object": obj, "demo": demo, "noise": noise, "frames": rep["frames"], "train_s": round(secs, 2),
                   "train_fps": round(rep["frames"] / secs, 2), "stage_share": rep["stage_share"], **ev}
            rows.append(row)
            print(_line(row), flush=True)
    res = {"machine": {"cpus": os.cpu_count(), "python": platform.python_version()}, "seed": args.seed,
           "targets": {"tracking_mean_mm": 10, "tracking_max_frame_mm": 30, "object_translation_mean_mm": 3,
                       "object_rotation_mean_deg": 2, "midpoint_error_frames_max": 2,
                       "interval_offset_error_frames_max": 3, "train_fps_300_frames": 5},
           "rows": rows}
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(res, indent=1) + "\n")
    print(f"wrote {RESULTS}")


def _line(r):
    f = lambda v: "-" if v is None else (f"{v:.2f}" if isinstance(v, float) else str(v))  # noqa: E731
    return (f"{r['object']:<7} {r['noise']:<8} frames {r['frames']:>4}  fps {f(r['train_fps']):>6}  "
            f"track {f(r['tracking_mean_mm'])}/{f(r['tracking_max_frame_mm'])} mm  "
            f"obj {f(r['object_translation_mean_mm'])} mm {f(r['object_rotation_mean_deg'])} deg  "
            f"trans {r['transitions_found']}/{r['transitions_truth']} (+{r['transitions_spurious']}) "
            f"mid {f(r['midpoint_error_frames_max'])} fr  intervals {f(r['interval_offset_error_frames_mean'])}/"
            f"{f(r['interval_offset_error_frames_max'])} fr")


if __name__ == "__main__":
    sys.exit(main())
