"""Command line: parse, read, run, write. All work happens in :mod:`hoconv.api`.

Exit status: 0 ok, 2 bad input or usage (one-line message, no traceback unless -v), 1 internal
error.
"""
from __future__ import annotations

import argparse
import json
import sys
import traceback

from . import __version__, api
from .errors import HoconvError, UsageError
from .progress import QUIET

COMMANDS = ("convert", "demo", "copy", "inspect", "plugins", "rigs", "rig", "preview", "simulate")
COMMANDS += ("train", "evaluate-training")  # issue 4: train / evaluate-training


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # one line, exit 2
        self.exit(2, f"{self.prog}: error: {message} (see '{self.prog} --help')\n")


def _common() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(add_help=False)
    p.add_argument("-v", "--verbose", action="store_true", default=argparse.SUPPRESS,
                   help="more output; tracebacks on errors")
    p.add_argument("-q", "--quiet", action="store_true", default=argparse.SUPPRESS,
                   help="no progress or informational output")
    p.add_argument("--json", action="store_true", default=argparse.SUPPRESS,
                   help="machine-readable JSON on stdout")
    return p


def build_parser() -> argparse.ArgumentParser:
    common = _common()
    p = _Parser(prog="hoconv", parents=[common],
                description="Add a data-driven hand animation to an object-animation asset. "
                            "'hoconv IN OUT' is short for 'hoconv convert IN OUT'.")
    p.add_argument("--version", action="version", version=f"hoconv {__version__}")
    sub = p.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)

    c = sub.add_parser("convert", parents=[common], help="object animation in, same asset with a hand out")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--in-place", action="store_true", help="allow OUT to be IN")
    c.add_argument("--rig", default="adult_right", help="hand rig: a name (see 'hoconv rigs') or a skinned .glb")
    c.add_argument("--hand", choices=("left", "right"), default=None, help="which hand (mirrors the rig if needed)")
    c.add_argument("--package", default=None, help="object package file (.hopkg)")
    c.add_argument("--packages", action="append", default=[], metavar="DIR", help="folder of packages (repeatable)")
    c.add_argument("--contacts", default=None, metavar="FILE", help="contacts JSON (DESIGN.md section 5)")
    c.add_argument("--passes", default=None, help="comma-separated passes to run, in order "
                                                  "(default keyposes,retarget,interpolate,blend)")
    c.add_argument("--alpha", type=float, default=None, help="blend weight of equation (3) (default 10)")
    c.add_argument("--object", default=None, metavar="NAME", help="the animated object's node")
    c.add_argument("--report", default=None, metavar="FILE.json", help="write the quality figures here")
    c.add_argument("-j", "--jobs", type=int, default=None, metavar="N",
                   help="processes to use (default: every core; the output is the same for any N)")
    c.add_argument("--allow-unreachable", action="store_true",
                   help="an unreachable contact is a warning (best pose kept), not an error")

    c = sub.add_parser("demo", parents=[common], help="convert every bundled example; print the figures")
    c.add_argument("-o", "--output", default="out", help="folder for the outputs and preview sheets")
    c.add_argument("--frames", type=int, default=6, help="frames per preview sheet")
    c.add_argument("-j", "--jobs", type=int, default=None, metavar="N",
                   help="processes to use (default: every core; the outputs are the same for any N)")

    c = sub.add_parser("copy", parents=[common], help="lossless round trip (format by OUT's extension)")
    c.add_argument("input")
    c.add_argument("output")
    c.add_argument("--in-place", action="store_true", help="allow OUT to be IN")

    c = sub.add_parser("inspect", parents=[common], help="nodes, animations, durations, skins, hoconv tags")
    c.add_argument("file")

    sub.add_parser("plugins", parents=[common], help="list plugins with version and hooks")
    sub.add_parser("rigs", parents=[common], help="list hand rigs")

    r = sub.add_parser("rig", parents=[common], help="rig tools")
    rsub = r.add_subparsers(dest="rig_command", metavar="RIGCOMMAND", parser_class=_Parser, required=True)
    rom = rsub.add_parser("rom", parents=[common], help="write a range-of-motion clip of a rig")
    rom.add_argument("rig", help="rig name (see 'hoconv rigs') or a skinned .glb")
    rom.add_argument("output")
    rom.add_argument("--fps", type=float, default=30.0)
    rom.add_argument("--seconds-per-dof", type=float, default=1.0)

    pv = sub.add_parser("preview", parents=[common], help="contact sheet PNG of an animated asset")
    pv.add_argument("file")
    pv.add_argument("-o", "--output", required=True, help="PNG to write")
    pv.add_argument("--frames", type=int, default=8)
    pv.add_argument("--size", default="320x240", help="size of one frame, WxH")

    # --- simulate (issue 3) ---
    sm = sub.add_parser("simulate", parents=[common], help="record a simulated structured-light capture")
    sm.add_argument("object", nargs="?")
    sm.add_argument("demo", nargs="?")
    sm.add_argument("-o", "--output", help="capture directory to write")
    sm.add_argument("--list", action="store_true", help="list objects and demos")
    sm.add_argument("--seed", type=int, default=0)
    sm.add_argument("--noise", default="default", help="none | default | high")
    sm.add_argument("--frames", type=int, default=None, help="record only the first N frames")
    sm.add_argument("--force", action="store_true", help="replace a non-empty output directory")
    sm.add_argument("--sensor", action="append", default=[], metavar="KEY=VALUE",
                    help="override a sensor parameter (repeatable), e.g. baseline=0.08 or "
                         "camera_position=-0.45,0.40,0.35 (default: the demonstration's own view)")
    sm.add_argument("--preview", help="also write a capture contact sheet PNG")

    # --- train / evaluate-training (issue 4) ---
    tr = sub.add_parser("train", parents=[common], help="train an object package from an RGB-D capture")
    tr.add_argument("capture", help="capture directory (DESIGN.md section 8)")
    tr.add_argument("-o", "--output", required=True, help="object package to write (.hopkg)")
    tr.add_argument("--report", help="folder for the figures (PNG) and every stage's numbers (JSON)")
    ev = sub.add_parser("evaluate-training", parents=[common],
                        help="compare a trained package with a simulated capture's ground truth")
    ev.add_argument("capture")
    ev.add_argument("package")
    # --- end train / evaluate-training ---
    return p


def _emit(args, data, text: str):
    if getattr(args, "json", False):
        print(json.dumps(data, indent=2, sort_keys=False, default=str))
    elif not getattr(args, "quiet", False) and text:
        print(text)


def _fmt_package(s: dict) -> str:
    lines = [f"{s['file']}: hoconv package {s['schema']} for object {s['object']!r} (sha256 {s['sha256'][:12]})"]
    for a in s["articulations"]:
        lines.append(f"  articulation {a.get('name')!r}: {a.get('type')} on node {a.get('node')!r}, range {a.get('range')}")
    for st in s["states"]:
        rng = ", ".join(f"{k} {v[0]:.3f}..{v[1]:.3f}" for k, v in (st.get("ranges") or {}).items())
        lines.append(f"  state {st.get('name')!r}" + (f": {rng}" if rng else "") +
                     (f" ({st['kind']})" if st.get("kind") else ""))
    for t in s["transitions"]:
        lines.append(f"  transition {t.get('from')!r} -> {t.get('to')!r}" +
                     (f", {t['duration']:.3f} s" if isinstance(t.get("duration"), (int, float)) else ""))
        for h in t.get("hand_intervals", []):
            lines.append(f"    hand interval {h.get('start', 0):+.3f} .. {h.get('end', 0):+.3f} s from the object midpoint")
    prov = s.get("provenance") or {}
    if prov:
        lines.append(f"  trained from {prov.get('capture')!r} with hoconv {prov.get('tool_version')}")
    return "\n".join(lines)


def _fmt_inspect(s: dict) -> str:
    if s.get("format") == "hopkg":
        return _fmt_package(s)
    if s.get("format") == "usd":
        from hoconv_plugins.usd.asset import format_summary
        return format_summary(s)
    head = f"{s['file']}: glTF {s['version']}"
    if s.get("format") == "fbx":
        head = f"{s['file']}: FBX, read as glTF {s['version']} by {s.get('converted_by', 'Blender')}"
    lines = [head + (f", generator {s['generator']}" if s.get("generator") else ""),
             f"  scenes {s['scenes']}, nodes {len(s['nodes'])}, meshes {len(s['meshes'])}, "
             f"materials {s['materials']}, images {s['images']}, skins {len(s['skins'])}, "
             f"animations {len(s['animations'])}"]
    if s["extensionsUsed"]:
        lines.append(f"  extensions: {', '.join(s['extensionsUsed'])}")
    lines.append("  nodes:")
    for n in s["nodes"]:
        bits = [f"{k} {n[k]}" for k in ("mesh", "skin", "camera") if k in n]
        if "hoconv" in n:
            bits.append(f"hoconv {json.dumps(n['hoconv'], sort_keys=True)}")
        depth, p = 0, n["parent"]
        while p is not None:
            depth += 1
            p = s["nodes"][p]["parent"]
        lines.append(f"    {'  ' * depth}{n['name']}" + (f"  ({', '.join(bits)})" if bits else ""))
    for a in s["animations"]:
        lines.append(f"  animation {a['name']!r}: {a['start']:.3f}-{a['end']:.3f} s ({a['duration']:.3f} s), "
                     f"{a['channels']} channels, {'/'.join(a['interpolations'])}")
    for k in s["skins"]:
        lines.append(f"  skin {k['name']!r}: {k['joints']} joints")
    for o in s["objects"]:
        lines.append(f"  hoconv object: node {o['node']!r} -> {o.get('object')!r}")
    if s.get("hoconv"):
        lines.append(f"  hoconv record: {json.dumps(s['hoconv'], sort_keys=True)[:300]}")
    return "\n".join(lines)


def _check_jobs(args) -> None:
    if args.jobs is not None and args.jobs < 1:
        raise UsageError(f"--jobs must be a whole number >= 1, not {args.jobs}")


def run(args) -> int:
    cmd = args.command
    if cmd == "convert":
        _check_jobs(args)
        timings = {}
        info = api.convert(args.input, args.output, in_place=args.in_place, rig=args.rig, hand=args.hand,
                           package=args.package, packages=args.packages, contacts=args.contacts,
                           passes=args.passes, alpha=args.alpha, object=args.object, report=args.report,
                           allow_unreachable=args.allow_unreachable, timings=timings, jobs=args.jobs)
        for w in info.get("warnings", []):
            if not getattr(args, "quiet", False):
                print(f"hoconv: warning: {w}", file=sys.stderr)
        m = info["metrics"]
        text = (f"wrote {args.output}: {m['frames']} frames, package {info['package']['file']} "
                f"({info['package']['kind']}), contact error {m['contact_error_mm']:.3f} mm, penetration "
                f"{m.get('penetration_max_mm', 0):.2f} mm max / {m.get('penetration_mean_mm', 0):.2f} mm mean, "
                f"slip {m['slip_mm']:.2f} mm")
        if getattr(args, "verbose", False):
            text += "\n" + "\n".join(f"  {k:<12} {v * 1000:8.1f} ms" for k, v in timings.items())
        _emit(args, info, text)
    elif cmd == "demo":
        _check_jobs(args)
        info = api.demo(args.output, frames=args.frames, quiet=getattr(args, "quiet", False), jobs=args.jobs)
        _emit(args, info, info.get("table", ""))
    elif cmd == "copy":
        api.copy(args.input, args.output, in_place=args.in_place)
        _emit(args, {"input": args.input, "output": args.output}, f"wrote {args.output}")
    elif cmd == "inspect":
        s = api.inspect(args.file)
        _emit(args, s, _fmt_inspect(s))
    elif cmd == "plugins":
        from .plugin import describe_plugins
        ps = describe_plugins()
        _emit(args, ps, "\n".join(f"{p['name']:<12} {p['version']:<8} {p['module']:<28} {', '.join(p['hooks'])}"
                                  for p in ps))
    elif cmd == "rigs":
        rigs = [e.as_dict() for e in api.list_rigs()]
        _emit(args, rigs, "\n".join(f"{r['name']:<16} {r['side']:<6} {r['file']}  {r['description']}" for r in rigs))
    elif cmd == "rig":
        info = api.rig_rom(args.rig, args.output, fps=args.fps, seconds_per_dof=args.seconds_per_dof)
        _emit(args, info, f"wrote {args.output}: {info['frames']} frames, {info['duration']:.2f} s")
    elif cmd == "simulate":
        _simulate(args)
    # --- train / evaluate-training (issue 4) ---
    elif cmd == "train":
        info = api.train(args.capture, args.output, report=args.report)
        shares = ", ".join(f"{k} {v:.0%}" for k, v in info["stage_share"].items())
        _emit(args, info, f"wrote {args.output}: {info['object']}, states {', '.join(info['states'])}, "
                          f"{len(info['transitions'])} transitions, {info['frames']} frames in {info['seconds']:.1f} s "
                          f"({info['fps']:.1f} frames/s; {shares})")
    elif cmd == "evaluate-training":
        res = api.evaluate_training(args.capture, args.package)
        _emit(args, res, "\n".join(f"{k}: {v}" for k, v in res.items() if not isinstance(v, (list, dict))))
    # --- end train / evaluate-training ---
    elif cmd == "preview" and _is_capture(args.file):
        api.preview_capture(args.file, args.output, frames=args.frames)
        _emit(args, {"output": args.output}, f"wrote {args.output}")
    elif cmd == "preview":
        try:
            w, h = (int(x) for x in args.size.lower().split("x"))
        except ValueError:
            raise HoconvError(f"--size {args.size!r} is not WxH")
        api.preview(args.file, args.output, frames=args.frames, size=(w, h))
        _emit(args, {"output": args.output}, f"wrote {args.output}")
    return 0


def _is_capture(path) -> bool:
    from pathlib import Path
    return Path(path).is_dir() and (Path(path) / "capture.json").is_file()


def _simulate(args):
    if args.list:
        listing = api.simulate(list_only=True)
        _emit(args, listing, "\n".join(f"{o:<8} {d:<20} {desc}" for o, ds in listing.items() for d, desc in ds.items()))
        return
    if args.output is None:
        raise HoconvError("simulate needs -o DIR")
    sensor = {}
    for kv in args.sensor:
        k, sep, v = kv.partition("=")
        if not sep:
            raise HoconvError(f"--sensor {kv!r} is not KEY=VALUE")
        try:   # a number, or a vector as JSON ([x, y, z]) or comma-separated (x,y,z)
            sensor[k.strip()] = json.loads(f"[{v}]" if "," in v and not v.strip().startswith("[") else v)
        except ValueError:
            raise HoconvError(f"--sensor {kv!r}: value is not a number or a list of numbers (x,y,z)")
        if isinstance(sensor[k.strip()], list):
            sensor[k.strip()] = tuple(sensor[k.strip()])
    info = api.simulate(args.object, args.demo, args.output, seed=args.seed, noise=args.noise, frames=args.frames,
                        force=args.force, sensor=sensor, preview=args.preview)
    _emit(args, info, f"wrote {args.output}: {info['frames']} frames ({info['object']} {info['demo']}, seed {info['seed']})")


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    # the bare form 'hoconv IN OUT' is 'convert'
    positional = [a for a in argv if not a.startswith("-")]
    if positional and positional[0] not in COMMANDS:
        argv.insert(argv.index(positional[0]), "convert")
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    verbose = getattr(args, "verbose", False)
    QUIET[0] = getattr(args, "quiet", False)
    try:
        return run(args)
    except HoconvError as e:
        if verbose:
            traceback.print_exc()
        print(f"hoconv: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("hoconv: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        return 0
    except Exception as e:  # a bug: say so briefly
        if verbose:
            traceback.print_exc()
        print(f"hoconv: internal error: {type(e).__name__}: {e} (rerun with -v for a traceback)", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
