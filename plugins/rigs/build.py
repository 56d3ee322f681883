"""Build the bundled hand rigs and joint maps into ``rigs/`` (the ``hoconv_rigs`` data package).

Regenerate everything (deterministic: the same bytes on every run)::

    python -m hoconv_plugins.rigs.build            # into the installed hoconv_rigs folder (rigs/)
    python -m hoconv_plugins.rigs.build --out DIR  # somewhere else
    python -m hoconv_plugins.rigs.build --only adult_right

Each anatomy of :mod:`.anatomy` gives a right rig built here and a left rig that is its exact
mirror (:func:`hoconv_plugins.rigs.mirror.mirror_rig`). The skin is procedural: a signed distance
function (smooth union of tapered capsules along the bones, the palm, thenar and hypothenar
masses and a forearm stub) sampled on a grid, extracted with surface nets, projected onto the
zero level set and checked to be one closed, consistently wound, genus-0 surface. Skin weights
come from :mod:`.skinning`; each ``*_tip`` joint is put on the finger pad by a ray cast from the
distal bone axis (65 % along the distal phalanx) towards the palm side onto the final mesh.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from hoconv import so3
from hoconv.errors import RigError
from hoconv.hand import FINGERS, JOINT_INDEX, HandRig, finger_chain

from . import geometry as geo
from .anatomy import ANATOMIES, Anatomy, splay_dir
from .meshing import disambiguate, is_closed_sphere, project, relax, sample_grid, surface_nets, triangle_quality
from .sdf import HandShape, RoundCone
from .skinning import proximity_weights, top4

#: where along the distal phalanx (DIP -> end of the skin) the pad centre lies
PAD_FRACTION = 0.65
LONG = FINGERS[1:]
#: added to the palm bones' normalised distances so the web skin follows the fingers
PALM_PENALTY = 0.2
#: grid offsets (in voxels) tried in turn until the extracted surface is a clean sphere
_JITTER = ((0.0, 0.0, 0.0), (0.31, 0.17, 0.43), (0.57, 0.71, 0.13), (0.19, 0.53, 0.79))


def _t(v) -> tuple[float, float, float]:
    return tuple(float(x) for x in v)


def skeleton(an: Anatomy) -> dict:
    """Rest joint positions (26, 3), rotations (26, 3, 3) in rig space (right hand) and the
    points the skin is built around (finger ends, bone directions), before tips are placed."""
    pos = np.zeros((26, 3))
    rot = np.tile(np.eye(3), (26, 1, 1))
    up = np.array([0.0, 1.0, 0.0])
    radial = geo.radial_dir("right")
    ends, dirs = {}, {}
    for f in LONG:
        spec = an.fingers[f]
        cmc, mcp = np.array(spec.cmc), np.array(spec.mcp)
        d = splay_dir(spec.splay)
        pip = mcp + spec.lengths[0] * d
        dip = pip + spec.lengths[1] * d
        ends[f] = dip + spec.lengths[2] * d
        dirs[f] = d
        c = finger_chain(f)
        for name, p in zip(c[:4], (cmc, mcp, pip, dip)):
            pos[JOINT_INDEX[name]] = p
        rot[JOINT_INDEX[c[0]]] = geo.frame(mcp - cmc, up)
        for name in c[1:5]:
            rot[JOINT_INDEX[name]] = geo.frame(d, up)
    th = an.thumb
    p = np.array(th.cmc)
    c = finger_chain("thumb")
    for k, (name, d, length) in enumerate(zip(c[:3], th.dirs, th.lengths)):
        d = geo.unit(d)
        pos[JOINT_INDEX[name]] = p
        rot[JOINT_INDEX[name]] = geo.frame(d, geo.thumb_dorsal(d, up, radial))
        p = p + length * d
    ends["thumb"] = p
    dirs["thumb"] = geo.unit(th.dirs[2])
    rot[JOINT_INDEX["thumb_tip"]] = rot[JOINT_INDEX["thumb_distal"]]
    mid = pos[JOINT_INDEX["middle_proximal"]]
    pos[JOINT_INDEX["palm"]] = 0.5 * mid
    rot[JOINT_INDEX["palm"]] = geo.frame(mid, up)
    return {"pos": pos, "rot": rot, "ends": ends, "dirs": dirs}


def shape(an: Anatomy, sk: dict) -> tuple[HandShape, dict]:
    """The skin's signed distance function and, per weighted joint, its primitives."""
    pos = sk["pos"]
    P = lambda j: pos[JOINT_INDEX[j]]  # noqa: E731
    drop = np.array([0.0, -an.palm_drop, 0.0])
    wb, wt, wl = an.wrist
    stub = RoundCone(_t((0.0, -0.1 * wt, wl - wt)), _t((0.0, -0.1 * wt, -0.3 * wt)), wt, wt,
                     scale=(wb / wt, 1.0, 1.0))
    bones: dict[str, list] = {"wrist": [(stub, 0.0)]}
    palm = [stub]
    r0, r1 = an.palm_radius
    for f in LONG:
        cone = RoundCone(_t(P(f"{f}_metacarpal") + drop), _t(P(f"{f}_proximal") + drop), r0, r1)
        palm.append(cone)
        bones[f"{f}_metacarpal"] = [(cone, PALM_PENALTY)]
    th = an.thumb
    thumb_mc = RoundCone(_t(P("thumb_metacarpal")), _t(P("thumb_proximal")), th.radii[0], th.radii[1])
    thenar = RoundCone(*an.thenar)
    hypo = RoundCone(*an.hypothenar)
    palm += [thumb_mc, thenar, hypo]
    bones["thumb_metacarpal"] = [(thumb_mc, 0.0), (thenar, 0.25)]
    bones["little_metacarpal"].append((hypo, PALM_PENALTY))
    fingers = []
    for f in LONG:
        spec = an.fingers[f]
        c = finger_chain(f)
        r = spec.radii
        end_c = sk["ends"][f] - r[3] * sk["dirs"][f]
        segs = [RoundCone(_t(P(c[1])), _t(P(c[2])), r[0], r[1]),
                RoundCone(_t(P(c[2])), _t(P(c[3])), r[1], r[2]),
                RoundCone(_t(P(c[3])), _t(end_c), r[2], r[3])]
        fingers.append(tuple(segs))
        for name, s in zip(c[1:4], segs):
            bones[name] = [(s, 0.0)]
    r = th.radii
    end_c = sk["ends"]["thumb"] - r[3] * sk["dirs"]["thumb"]
    segs = [RoundCone(_t(P("thumb_proximal")), _t(P("thumb_distal")), r[1], r[2]),
            RoundCone(_t(P("thumb_distal")), _t(end_c), r[2], r[3])]
    fingers.append(tuple(segs))
    bones["thumb_proximal"] = [(segs[0], 0.0)]
    bones["thumb_distal"] = [(segs[1], 0.0)]
    hs = HandShape(tuple(palm), tuple(fingers), *an.blend)
    return hs, {j: bones[j] for j in geo.WEIGHTED_JOINTS}


def allowed_influences() -> dict[str, list[str]]:
    """Primary bone -> bones that may share its vertices (kinematic neighbourhood)."""
    palm = ["wrist"] + [f"{f}_metacarpal" for f in LONG]
    out = {}
    for b in palm:
        out[b] = palm + ["thumb_metacarpal"] + [f"{f}_proximal" for f in LONG]
    for f in LONG:
        chain = finger_chain(f)[:4]
        for b in chain[1:]:
            out[b] = list(chain)
    thumb = finger_chain("thumb")[:3]
    for b in thumb:
        out[b] = thumb + ["wrist", "index_metacarpal"]
    return out


def extract_skin(hs: HandShape, voxel: float) -> tuple[np.ndarray, np.ndarray, dict]:
    """Surface nets on the SDF, vertices projected onto the surface; the first grid offset of
    :data:`_JITTER` whose surface is a clean closed sphere wins."""
    lo, hi = hs.bounds(3 * voxel)
    last = None
    for attempt, off in enumerate(_JITTER):
        vals, origin = sample_grid(hs, lo, hi, voxel, offset=off)
        vals, flips = disambiguate(vals)
        verts, faces = surface_nets(vals, origin, voxel)
        grad = lambda p: hs.gradient(p, 0.05 * voxel)  # noqa: E731
        verts = project(hs, grad, verts, iterations=3, max_step=0.5 * voxel)
        verts = relax(hs, grad, verts, faces, iterations=3)
        verts = verts.astype(np.float32).astype(np.float64)  # as stored in the glb
        ok, rep = is_closed_sphere(verts, faces)
        rep["grid_offset"] = list(off)
        rep["attempt"] = attempt
        rep["sign_flips"] = flips
        if ok:
            fn = geo.face_normals(verts, faces)
            cen = verts[faces].mean(axis=1)
            g = geo.unit(hs.gradient(cen, 0.05 * voxel))
            rep["flipped_faces"] = int(np.sum(np.einsum("ij,ij->i", fn, g) < 0))
            rep.update(triangle_quality(verts, faces))
            return verts, faces, rep
        last = rep
    raise RigError(f"could not extract a clean closed skin surface: {last}")


def place_tips(sk: dict, verts: np.ndarray, faces: np.ndarray):
    """Tip joint positions on the pad surface and the outward normals there (5, 3)."""
    pos = sk["pos"].copy()
    normals = np.zeros((5, 3))
    dists = {}
    for k, f in enumerate(FINGERS):
        distal = finger_chain(f)[-2]
        jd = JOINT_INDEX[distal]
        length = float(np.linalg.norm(sk["ends"][f] - pos[jd]))
        origin = pos[jd] + PAD_FRACTION * length * sk["dirs"][f]
        palmar = -sk["rot"][jd][:, 1]
        hit = geo.raycast(verts, faces, origin, palmar, max_dist=length)
        if hit is None:
            raise RigError(f"{f}: the pad ray from the distal bone misses the skin")
        point, face, _ = hit
        pos[JOINT_INDEX[f"{f}_tip"]] = point
        normals[k] = geo.surface_normal_at(verts, faces, face, point)
        dists[f] = float(np.linalg.norm(point - origin))
    return pos, normals, dists


def build_right(an: Anatomy) -> HandRig:
    """The right-hand rig of anatomy ``an`` (tips placed, weights computed)."""
    t0 = time.perf_counter()
    sk = skeleton(an)
    hs, bones = shape(an, sk)
    verts, faces, checks = extract_skin(hs, an.voxel)
    pos, tip_normals, pad_depth = place_tips(sk, verts, faces)
    world = np.tile(np.eye(4), (26, 1, 1))
    world[:, :3, :3] = sk["rot"]
    world[:, :3, 3] = pos
    trans, rmat = geo.local_from_world(world)
    quats = so3.normalize(so3.from_matrix(rmat))
    # exact zeros instead of rounding noise in the file
    trans = np.where(np.abs(trans) < 1e-15, 0.0, trans)
    quats = np.where(np.abs(quats) < 1e-15, 0.0, quats)
    dense = proximity_weights(verts, faces, bones, allowed_influences())
    sj, sw = top4(dense)
    dofs = geo.default_dofs(sk["rot"], "right")
    skin_anatomy = {
        "hand_length": float(-verts[:, 2].min()),  # wrist joint plane to the middle fingertip
        "hand_breadth": _breadth_at_knuckles(verts, faces, sk),
        "palm_thickness": _palm_thickness(verts, faces, sk),
        "middle_finger_length": float(-verts[:, 2].min() + sk["pos"][JOINT_INDEX["middle_proximal"], 2]),
        "pad_depth": pad_depth,
    }
    rig = HandRig(
        name=f"{an.name}_right", side="right", rest_translations=trans, rest_rotations=quats,
        dofs=dofs, vertices=verts, faces=faces, skin_joints=sj, skin_weights=sw,
        tip_normals=tip_normals, description=f"{an.description}; right hand",
        meta={"skin_anatomy": skin_anatomy,
              "mesh_checks": {k: checks[k] for k in ("watertight", "winding_consistent", "components",
                                                     "euler", "flipped_faces")},
              "build": {"method": "SDF smooth union of tapered capsules, surface nets, projected",
                        "voxel": round(an.voxel, 9), "grid_offset": checks["grid_offset"],
                        "pad_fraction": PAD_FRACTION},
              "build_seconds": time.perf_counter() - t0},
    )
    return rig


def _breadth_at_knuckles(verts: np.ndarray, faces: np.ndarray, sk: dict) -> float:
    """Skin breadth across the knuckles: between the skin points hit by rays along -X and +X
    from the middle of the index-little MCP line."""
    a = sk["pos"][JOINT_INDEX["index_proximal"]]
    b = sk["pos"][JOINT_INDEX["little_proximal"]]
    o = 0.5 * (a + b)
    hits = [geo.raycast(verts, faces, o, d) for d in ((-1.0, 0.0, 0.0), (1.0, 0.0, 0.0))]
    return float(hits[1][0][0] - hits[0][0][0])


def _palm_thickness(verts: np.ndarray, faces: np.ndarray, sk: dict) -> float:
    """Skin thickness through the palm joint (rays along +Y and -Y)."""
    o = sk["pos"][JOINT_INDEX["palm"]]
    hits = [geo.raycast(verts, faces, o, d) for d in ((0.0, 1.0, 0.0), (0.0, -1.0, 0.0))]
    return float(hits[0][0][1] - hits[1][0][1])


def build_maps(out: Path) -> list[Path]:
    from .maps import MAPS

    out = out / "maps"
    out.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, data in MAPS.items():
        p = out / f"{name}.json"
        p.write_text(json.dumps(data, indent=2, ensure_ascii=False) + "\n", encoding="utf-8", newline="\n")
        paths.append(p)
    return paths


def default_out() -> Path:
    from . import data_dir

    return data_dir()


def build(out: Path, only: list[str] | None = None, log=print) -> list[dict]:
    """Build the rigs (and the joint maps) into ``out``; return one report per rig."""
    from .io import save_rig
    from .mirror import mirror_rig

    out = Path(out)
    reports = []
    build_maps(out)
    for an in ANATOMIES.values():
        names = [f"{an.name}_right", f"{an.name}_left"]
        if only and not any(n in only for n in names):
            continue
        t0 = time.perf_counter()
        right = build_right(an)
        dt = time.perf_counter() - t0
        for rig in (right, mirror_rig(right)):
            if only and rig.name not in only:
                continue
            glb, js = save_rig(rig, out)
            a = rig.anatomy()
            rep = {"name": rig.name, "glb": str(glb), "json": str(js), "seconds": round(dt, 2),
                   "vertices": len(rig.vertices), "faces": len(rig.faces),
                   "joint_hand_length": a["hand_length"], "joint_palm_width": a["palm_width"],
                   "skin": rig.meta["skin_anatomy"], **rig.meta["mesh_checks"]}
            reports.append(rep)
            sa = rep["skin"]
            log(f"{rig.name}: {rep['vertices']} vertices, {rep['faces']} faces, hand length "
                f"{sa['hand_length'] * 100:.1f} cm, breadth {sa['hand_breadth'] * 100:.1f} cm, "
                f"{dt:.1f} s -> {glb.name}, {js.name}")
    return reports


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m hoconv_plugins.rigs.build", description=__doc__.split("\n")[0])
    p.add_argument("--out", type=Path, default=None, help="output folder (default: the hoconv_rigs data folder)")
    p.add_argument("--only", action="append", default=None, help="build only this rig (repeatable)")
    args = p.parse_args(argv)
    out = args.out or default_out()
    build(out, args.only)
    return 0


if __name__ == "__main__":
    sys.exit(main())
