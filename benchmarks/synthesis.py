"""Synthesis benchmark (issue 5): quality and speed over the four examples.

    python benchmarks/synthesis.py [--work DIR] [--scaling 1,10,100] [--skip-clients]

For every example (``examples/<name>.glb``):

* converts it with the object's package (an ORACLE package built from a seed-0 simulated
  demonstration unless ``--package-dir`` holds trained ones), checks the output with the Khronos
  glTF-Validator and three.js (SkinnedMesh + clip length), and reports contact error,
  penetration, grasp slip, the largest per-frame joint rotation step, SPARC;
* reproduction: the object track of a **held-out** demonstration (seed 7: other timing and
  variation, never used for the package) is written as an object animation (with the press
  contacts of that demonstration) and animated with the demonstrator's own skeleton; the mean
  joint distance to that demonstration's ground truth is the reproduction error;
* a naive baseline on the same inputs: at every key frame the nearest observed pose (contacts:
  nearest fingertip; transitions: the observed pose at the transition midpoint), linear
  interpolation between key frames, angles copied onto the rig;
* the held-out demonstration's own ground truth, measured the same way (largest rotation step,
  SPARC): the range of a real hand, against which a step is or is not a pop;
* speed: ``hoconv examples/phone_dial.glb`` wall time (a fresh process, start-up included), the
  per-pass times, and the time for the phone animation stretched to 1x/10x/100x frames.

Prints a table and writes ``benchmarks/results/synthesis.json``.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

CLI_RUNS = 5          # fresh-process runs of the phone example (median reported)
ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "examples"))

EXAMPLES = (("phone_dial", "phone", "open-dial-close"), ("camera_zoom", "camera", "zoom-out-in"),
            ("cup_pour", "cup", "grasp-lift-release"), ("pestle_crush", "pestle", "hold"))
HELD_OUT_SEED = 7


def capture(work: Path, obj: str, demo: str, seed: int) -> Path:
    from hoconv_plugins.structured_light.recorder import record
    d = work / "captures" / f"{obj}_s{seed}"
    d.parent.mkdir(parents=True, exist_ok=True)
    if not (d / "groundtruth" / "frames.npz").is_file():
        record(obj, demo, d, seed=seed, write_images=False, force=True, progress=False)
    return d


def package_for(work: Path, obj: str, demo: str, package_dir: Path | None) -> Path:
    from hoconv import package
    from hoconv_plugins.synthesis.oracle import oracle_package
    if package_dir is not None and (package_dir / f"{obj}.hopkg").is_file():
        return package_dir / f"{obj}.hopkg"
    p = work / "packages" / f"{obj}.hopkg"
    if not p.is_file():
        p.parent.mkdir(parents=True, exist_ok=True)
        package.save(oracle_package(capture(work, obj, demo, 0)), p)
    return p


# --- held-out demonstration as an object animation ---------------------------------------------
def held_out_asset(cap: Path, out: Path) -> Path:
    """The held-out demonstration's object track keyframed at every frame (LINEAR), with its
    press contacts (first frame of each press) as hoconv contacts."""
    import hoconv
    from hoconv import so3
    from hoconv_plugins.gltf.document import write_glb

    meta = json.loads((cap / "groundtruth" / "meta.json").read_text())
    with np.load(cap / "groundtruth" / "frames.npz") as z:
        gt = {k: z[k] for k in z.files}
    obj = meta["object"]["object"]
    asset = hoconv.read(ROOT / "examples" / "objects" / f"{obj}.glb")
    doc = asset.doc
    j = doc.json
    names = [n.get("name") for n in j["nodes"]]
    times = gt["times"].astype(np.float32)
    t_acc = doc.add_accessor(times[:, None], 5126, "SCALAR", minmax=True)
    an = {"name": "held_out", "samplers": [], "channels": []}

    def ch(node, path, vals):
        o = doc.add_accessor(np.asarray(vals, np.float32), 5126, "VEC4" if path == "rotation" else "VEC3")
        an["samplers"].append({"input": t_acc, "output": o, "interpolation": "LINEAR"})
        an["channels"].append({"sampler": len(an["samplers"]) - 1, "target": {"node": node, "path": path}})

    root = names.index(obj)
    t, q, _ = so3.decompose(gt["object_pose"])
    ch(root, "translation", t)
    ch(root, "rotation", so3.continuous(q))
    for k, a in enumerate(meta["object"]["articulations"]):
        i = names.index(a["node"])
        node = j["nodes"][i]
        rest_t = np.array(node.get("translation", [0, 0, 0]))
        rest_q = np.array(node.get("rotation", [0, 0, 0, 1]))
        v = gt["articulations"][:, meta["articulations"].index(a["name"])]
        if a["type"] == "revolute":
            ch(i, "rotation", so3.multiply(rest_q, so3.from_axis_angle(a["axis"], v)))
        else:
            ch(i, "translation", rest_t + so3.rotate(rest_q, np.outer(v, a["axis"])))
    j["animations"] = [an]
    contacts, prev = [], set()
    for f, cs in enumerate(meta["contacts"]):
        now = {(c[0], c[1]) for c in cs if c[2] == "press"}
        for finger, target in sorted(now - prev):
            if target in names:
                contacts.append({"time": float(round(float(times[f]), 6)), "finger": finger, "target": target})
        prev = now
    j["nodes"][root]["extras"]["hoconv"]["contacts"] = contacts
    write_glb(doc, out)
    return out


def reproduction(asset_path: Path, cap: Path, pkg_path: Path, baseline: bool) -> dict:
    import hoconv
    from hoconv import package
    from hoconv_plugins.synthesis import geometry as geo
    from hoconv_plugins.synthesis.pipeline import synthesize

    pkg = package.load(pkg_path)
    demo = geo.demonstrator_rig(pkg)
    asset = hoconv.read(asset_path)
    with np.load(cap / "groundtruth" / "frames.npz") as z:
        gt_t, gt_j = z["times"], z["joints_world"]
    if baseline:
        motion, state = naive(asset, pkg, demo)
    else:
        motion, state = synthesize(asset, pkg, demo, allow_unreachable=True)
    jw = demo.world(motion.wrist, motion.rotations)[..., :3, 3]
    gen = np.stack([np.stack([np.interp(gt_t, motion.times, jw[:, k, d]) for d in range(3)], -1)
                    for k in range(26)], 1)
    err = np.linalg.norm(gen - gt_j, axis=-1)
    return {"reproduction_mm": round(float(err.mean()) * 1000, 3),
            "reproduction_p95_mm": round(float(np.percentile(err, 95)) * 1000, 3)}


def demonstrated(cap: Path) -> dict:
    """The held-out demonstration's own smoothness, computed as the metrics compute it: the
    largest per-frame rotation step of a finger joint and the SPARC of the mean fingertip speed
    (a real hand's range: what "no pop" is measured against)."""
    from hoconv import so3
    from hoconv.hand import JOINTS
    from hoconv_plugins.synthesis import geometry as geo
    from hoconv_plugins.synthesis.metrics import sparc

    with np.load(cap / "groundtruth" / "frames.npz") as z:
        t, rot, jw = z["times"], so3.normalize(z["hand_rotations"]), z["joints_world"]
    fingers = [k for k, j in enumerate(JOINTS) if j not in ("wrist", "palm") and not j.endswith("_tip")]
    step = np.degrees(so3.angle_between(rot[1:, fingers], rot[:-1, fingers]))
    fps = 30.0
    grid = np.arange(t[0], t[-1] + 1e-9, 1.0 / fps)
    tips = np.stack([np.stack([np.interp(grid, t, jw[:, j, d]) for d in range(3)], -1) for j in geo.TIP_INDEX], 1)
    speed = np.linalg.norm(np.diff(tips, axis=0), axis=-1).mean(axis=1) * fps
    return {"max_rotation_step_deg": round(float(step.max()), 4), "sparc": round(sparc(speed, fps), 4)}


# --- the naive baseline -------------------------------------------------------------------------
def naive(asset, pkg, rig):
    """Nearest observed pose at each key frame + linear interpolation; angles copied to the rig."""
    from hoconv_plugins.synthesis import geometry as geo
    from hoconv_plugins.synthesis.keyposes import _nearest_state, medoid_pose, state_prior
    from hoconv_plugins.synthesis.pipeline import _reference_rotation, finish
    from hoconv_plugins.synthesis.state import Key, SynthState
    from hoconv_plugins.synthesis.track import object_track
    from hoconv.hand import JOINT_INDEX

    track = object_track(asset, pkg)
    ref = _reference_rotation(pkg)
    keys = []
    for tr in track.transitions:
        for k, t in enumerate(pkg.transitions):
            if t["from"] == tr.src and t["to"] == tr.dst:
                rel = pkg.arrays[f"transition/{k}/times"]
                i = int(np.argmin(np.abs(rel)))
                keys.append(Key(tr.midpoint, "transition_start", geo.make_pose(
                    pkg.arrays[f"transition/{k}/wrist"][i], pkg.arrays[f"transition/{k}/angles"][i], ref)))
                break
    for c in track.contacts:
        ang, wr, jn = state_prior(pkg, _nearest_state(track, c.frame))
        i = int(np.argmin(np.linalg.norm(jn[:, JOINT_INDEX[f"{c.finger}_tip"]] - c.target_obj, axis=1)))
        keys.append(Key(c.time, "contact", geo.make_pose(wr[i], ang[i], ref)))
    if not keys:
        keys.append(Key(float(track.times[0]), "state", medoid_pose(pkg, _nearest_state(track, 0), ref)))
    keys.sort(key=lambda k: k.time)
    kt = np.array([k.time for k in keys])
    kp = np.stack([k.pose for k in keys])
    poses = np.stack([np.interp(track.times, kt, kp[:, d]) for d in range(26)], 1)
    demo = geo.demonstrator_rig(pkg)
    sign = np.array([np.sign(np.dot(a.axis, b.axis)) or 1.0 for a, b in zip(demo.dofs, rig.dofs)])
    poses[:, 6:] *= sign
    sdf = geo.ObjectSDF(track.parts) if track.parts else None
    st = SynthState(track=track, package=pkg, rig=rig, demonstrator=demo, hand=rig, ref=ref,
                    options={"_sdf": sdf}, space="rig", keys=tuple(keys), poses=poses)
    return finish(st)


def naive_metrics(src: Path, pkg_path: Path) -> dict:
    import hoconv
    from hoconv import package
    from hoconv_plugins.synthesis import metrics
    rig = hoconv.load_rig("adult_right")
    motion, state = naive(hoconv.read(src), package.load(pkg_path), rig)
    m = metrics.compute(state, motion)
    m.pop("contacts")
    return m


# --- speed -------------------------------------------------------------------------------------
def stretched_phone(work: Path, factor: int) -> Path:
    """The phone example with every key time multiplied by ``factor`` (frames x factor)."""
    import hoconv
    from hoconv_plugins.gltf.document import write_glb
    a = hoconv.read(ROOT / "examples" / "phone_dial.glb")
    doc = a.doc
    for an in doc.json["animations"]:
        for s in an["samplers"]:
            acc = doc.json["accessors"][s["input"]]
            t = doc.read_accessor(s["input"])[:, 0] * factor
            s["input"] = doc.add_accessor(t.astype(np.float32)[:, None], 5126, "SCALAR", minmax=True)
            del acc
    root = [n for n in doc.json["nodes"] if n.get("name") == "phone"][0]
    for c in root["extras"]["hoconv"]["contacts"]:
        c["time"] = round(c["time"] * factor, 6)
    out = work / f"phone_x{factor}.glb"
    write_glb(doc, out)
    return out


def _loop_seconds() -> float:
    """This machine's speed at the moment: seconds for a 3-million-step Python loop. The host
    does not always give this VM its two cores (the same conversion took 1.3 s and 4 s within
    the hour): the CLI times scale with it, so runs are compared at the same loop time."""
    t = time.perf_counter()
    s = 0
    for i in range(3_000_000):
        s += i
    return round(time.perf_counter() - t, 3)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--work", default=str(ROOT / "build" / "bench_synthesis"))
    ap.add_argument("--package-dir", default=None, help="folder of trained packages to use instead of oracles")
    ap.add_argument("--scaling", default="1,10,100")
    ap.add_argument("--skip-clients", action="store_true")
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "synthesis.json"))
    args = ap.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    pdir = Path(args.package_dir) if args.package_dir else None
    import hoconv
    from hoconv import package
    import make_examples

    results = {"examples": {}, "speed": {}}
    outs = []
    for name, obj, demo in EXAMPLES:
        src = ROOT / "examples" / f"{name}.glb"
        if not src.is_file():
            make_examples.make(name)
        pkg = package_for(work, obj, demo, pdir)
        kind = package.load(pkg).meta.get("provenance", {}).get("kind", "trained")
        out = work / f"{name}_hand.glb"
        t = time.perf_counter()
        rep = hoconv.convert(src, out, package=pkg, allow_unreachable=True)
        wall = time.perf_counter() - t
        again = work / f"{name}_hand_again.glb"
        hoconv.convert(src, again, package=pkg, allow_unreachable=True)
        m = dict(rep["metrics"])
        contacts = m.pop("contacts")
        row = {"package": kind, "hoconv": m, "contacts": contacts, "warnings": rep["warnings"],
               "timings_s": rep["timings"], "convert_s_in_process": round(wall, 3),
               "byte_identical": again.read_bytes() == out.read_bytes()}
        row["baseline"] = naive_metrics(src, pkg)
        if obj != "pestle":
            cap = capture(work, obj, demo, HELD_OUT_SEED)
            ho = held_out_asset(cap, work / f"{obj}_held_out.glb")
            row["hoconv"].update(reproduction(ho, cap, pkg, baseline=False))
            row["baseline"].update(reproduction(ho, cap, pkg, baseline=True))
            row["demonstration"] = demonstrated(cap)
        results["examples"][name] = row
        outs.append((name, out))
        print(f"{name}: done", file=sys.stderr, flush=True)
    if not args.skip_clients:
        from clients import three_load, validate
        for name, out in outs:
            v = validate(out)
            s = three_load(out)
            a = hoconv.read(ROOT / "examples" / f"{name}.glb")
            dur = a.time_range()[1] - a.time_range()[0]
            results["examples"][name]["validator"] = {"errors": v["numErrors"], "warnings": v["numWarnings"]}
            results["examples"][name]["three"] = {
                "ok": bool(s.get("ok")), "skinned_meshes": len(s.get("skinnedMeshes", [])),
                "clip_s": max((c["duration"] for c in s.get("animations", [])), default=0.0), "object_clip_s": dur}
    # speed: fresh processes, start-up included (CLI_RUNS of them: this machine's speed varies by
    # up to 3.5x as the host takes its cores away; the median is the figure, the fastest and every
    # run are kept too, and the machine's speed around them, _loop_seconds)
    pkg = package_for(work, "phone", "open-dial-close", pdir)
    # hoconv's own modules byte-compiled first, as an install has them (pip compiles what it
    # installs; an editable checkout under PYTHONDONTWRITEBYTECODE would otherwise compile its
    # ~40 modules from source in every run: 0.12 s here)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(ROOT / "hoconv"), str(ROOT / "plugins")],
                   check=True, stdout=subprocess.DEVNULL)
    walls = []
    results["speed"]["python_loop_3m_s_before"] = _loop_seconds()
    for _ in range(CLI_RUNS):
        t = time.perf_counter()
        subprocess.run([sys.executable, "-m", "hoconv", str(ROOT / "examples" / "phone_dial.glb"), str(work / "cli.glb"),
                        "--package", str(pkg), "--allow-unreachable", "-q"], check=True)
        walls.append(round(time.perf_counter() - t, 3))
    results["speed"]["python_loop_3m_s_after"] = _loop_seconds()
    results["speed"]["phone_cli_wall_s"] = round(float(np.median(walls)), 3)
    results["speed"]["phone_cli_wall_min_s"] = min(walls)
    results["speed"]["phone_cli_runs_s"] = walls
    results["speed"]["phone_per_pass_s"] = results["examples"]["phone_dial"]["timings_s"]
    scaling = {}
    for f in [int(x) for x in args.scaling.split(",") if x]:
        src = stretched_phone(work, f)
        timings = {}
        t = time.perf_counter()
        rep = hoconv.convert(src, work / f"phone_x{f}_hand.glb", package=pkg, allow_unreachable=True, timings=timings)
        scaling[f"{f}x"] = {"frames": rep["metrics"]["frames"], "wall_s": round(time.perf_counter() - t, 3),
                            "per_pass_s": {k: round(v, 3) for k, v in timings.items()}}
        print(f"scaling {f}x: {scaling[f'{f}x']['wall_s']} s", file=sys.stderr, flush=True)
    results["speed"]["scaling"] = scaling
    # table
    figs = [("contact_error_mm", "contact mm"), ("penetration_max_mm", "pen max"), ("penetration_mean_mm", "pen mean"),
            ("slip_mm", "slip mm"), ("max_rotation_step_deg", "step deg"), ("sparc", "SPARC"),
            ("reproduction_mm", "repro mm")]
    print(f"{'example':<14}{'who':<9}" + "".join(f"{h:>11}" for _, h in figs) + f"{'valid':>8}{'three':>7}")
    # (demonstration: the held-out demonstration's own ground truth, a real hand's steps and SPARC)
    for name, row in results["examples"].items():
        for who in ("hoconv", "baseline", "demonstration"):
            if who not in row:
                continue
            m = row[who]
            vals = "".join(f"{m[k]:>11.3f}" if isinstance(m.get(k), (int, float)) else f"{'-':>11}" for k, _ in figs)
            extra = ""
            if who == "hoconv" and "validator" in row:
                extra = f"{row['validator']['errors']}/{row['validator']['warnings']:>3}".rjust(8) + \
                        f"{'ok' if row['three']['ok'] and row['three']['skinned_meshes'] else 'FAIL':>7}"
            print(f"{name:<14}{who[:8]:<9}{vals}{extra}")
    sp = results["speed"]
    print(f"phone: {sp['phone_cli_wall_s']} s wall (CLI, start-up included; median of {CLI_RUNS}, fastest "
          f"{sp['phone_cli_wall_min_s']} s; machine: 3M-step Python loop {sp['python_loop_3m_s_before']} s before, "
          f"{sp['python_loop_3m_s_after']} s after); scaling: " +
          ", ".join(f"{k} {v['frames']} frames {v['wall_s']} s" for k, v in sp["scaling"].items()))
    out = Path(args.out)
    results["packages"] = "trained (" + str(pdir) + ")" if pdir else "ORACLE (simulator ground truth, seed 0)"
    out.write_text(json.dumps(results, indent=1, default=float) + "\n")
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
