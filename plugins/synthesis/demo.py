"""``hoconv demo [-o DIR]``: the README's main job.

Converts every example animation in ``examples/`` (made by ``examples/make_examples.py`` if
missing). For each object it uses the package the normal lookup finds; if there is none it
simulates a demonstration and trains a package with an ingestor plugin
(``hoconv_register_ingestors``); only if no ingestor is installed (or training fails) it builds an
ORACLE package from the simulation's ground truth and says so in the table. Writes
``DIR/<example>.glb``, ``DIR/<example>.png`` (preview sheet) and ``DIR/<example>.json`` (report).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

EXAMPLES = (("phone_dial", "phone", "open-dial-close"), ("camera_zoom", "camera", "zoom-out-in"),
            ("cup_pour", "cup", "grasp-lift-release"), ("pestle_crush", "pestle", "hold"))
ROOT = Path(__file__).resolve().parents[2]


def _say(quiet, msg):
    if not quiet:
        print(msg, file=sys.stderr, flush=True)


def ensure_package(object_id: str, demo: str, work: Path, quiet=False, seed: int = 0) -> tuple[Path, str]:
    """(package path, kind) for ``object_id``: found, trained, or ORACLE (ground truth)."""
    from hoconv import api, package as pkgmod
    from hoconv.errors import HoconvError
    from hoconv.plugin import get_plugin_manager

    try:
        p = pkgmod.find_package(object_id, packages=[work / "packages"])
        kind = pkgmod.load(p).meta.get("provenance", {}).get("kind", "trained")
        return p, kind
    except HoconvError:
        pass
    (work / "packages").mkdir(parents=True, exist_ok=True)
    cap = work / "captures" / f"{object_id}_{demo}_s{seed}"
    if not (cap / "capture.json").is_file():
        _say(quiet, f"hoconv demo: simulating {object_id} {demo} (no package found) ...")
        api.simulate(object_id, demo, cap, seed=seed, force=True)
    out = work / "packages" / f"{object_id}.hopkg"
    ingestors = [i for group in get_plugin_manager().hook.hoconv_register_ingestors() for i in (group or [])]
    for ing in ingestors:
        try:
            _say(quiet, f"hoconv demo: training {object_id} with ingestor {ing.name} ...")
            ing.train(cap, out)
            return out, "trained"
        except Exception as e:  # noqa: BLE001 - fall back to the oracle, loudly
            _say(quiet, f"hoconv demo: training with {ing.name} failed ({e}); using an ORACLE package")
    from hoconv.package import save

    from .oracle import oracle_package
    _say(quiet, f"hoconv demo: no training plugin available: building an ORACLE package for {object_id} "
                f"from the simulator's ground truth")
    save(oracle_package(cap), out)
    return out, "oracle"


def _cost(src: Path) -> float:
    """A rough cost of converting ``src``: its contacts (each a chain of pose solves), plus one."""
    from hoconv import api
    try:
        doc = api.read(src).doc
        return 1.0 + sum(len(((n.get("extras") or {}).get("hoconv") or {}).get("contacts") or [])
                         for n in doc.json.get("nodes", []))
    except Exception:  # noqa: BLE001 - only a scheduling hint: the conversion reports any problem
        return 1.0


def run_demo(out="out", *, frames: int = 6, quiet: bool = False, examples=None, jobs=None, **options) -> dict:
    """Packages first (found, or simulated and trained, one object after the other), then the
    examples converted side by side (``jobs`` processes, default every core: each conversion then
    runs on one; the outputs are the same for any number)."""
    from hoconv import api, parallel

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    todo = []
    for name, object_id, demo in EXAMPLES:
        if examples and name not in examples:
            continue
        src = ROOT / "examples" / f"{name}.glb"
        if not src.is_file():
            sys.path.insert(0, str(ROOT / "examples"))
            import make_examples
            make_examples.make(name)
        pkg, kind = ensure_package(object_id, demo, out, quiet)
        todo.append((name, src, pkg, kind))

    def one(item):
        name, src, pkg, kind = item
        rep = api.convert(src, out / f"{name}.glb", package=pkg, report=out / f"{name}.json",
                          allow_unreachable=True, **options)
        api.preview(out / f"{name}.glb", out / f"{name}.png", frames=frames)
        m = rep["metrics"]
        return {"example": name, "package": kind, "frames": m["frames"],
                "contact_mm": m["contact_error_mm"], "pen_max_mm": m.get("penetration_max_mm"),
                "pen_mean_mm": m.get("penetration_mean_mm"), "slip_mm": m["slip_mm"],
                "step_deg": m["max_rotation_step_deg"], "sparc": m["sparc"],
                "seconds": rep["timings"]["total"], "warnings": len(rep["warnings"])}

    with parallel.using(jobs):
        if len(todo) > 1 and parallel.jobs() > 1 and parallel.can_fork():
            _say(quiet, f"hoconv demo: converting {len(todo)} examples on {min(parallel.jobs(), len(todo))} processes ...")
        rows = parallel.map_blocks(one, todo, cost=[_cost(src) for _n, src, _p, _k in todo])
    for r in rows:
        _say(quiet, f"hoconv demo: wrote {out / (r['example'] + '.glb')} and {out / (r['example'] + '.png')}")
    head = f"{'example':<14}{'package':<9}{'frames':>7}{'contact':>9}{'pen max':>9}{'pen mean':>9}" \
           f"{'slip':>8}{'step':>8}{'sparc':>8}{'s':>7}"
    lines = [head, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['example']:<14}{r['package']:<9}{r['frames']:>7}{r['contact_mm']:>9.3f}"
                     f"{(r['pen_max_mm'] or 0):>9.2f}{(r['pen_mean_mm'] or 0):>9.2f}{r['slip_mm']:>8.2f}"
                     f"{r['step_deg']:>8.2f}{r['sparc']:>8.2f}{r['seconds']:>7.1f}")
    lines.append("(mm; step = largest per-frame finger joint rotation, degrees; package 'oracle' = built from "
                 "simulator ground truth, not trained)")
    table = "\n".join(lines)
    (out / "demo.json").write_text(json.dumps(rows, indent=1) + "\n")
    return {"rows": rows, "table": table}
