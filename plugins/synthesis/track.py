"""Object track: what synthesis needs from the asset (issue 5 item 1, DESIGN.md sections 3 and 5).

:func:`object_track` samples the animated object at a regular frame rate (plus every contact
time) with the asset's own sampler interpolation (LINEAR / STEP / CUBICSPLINE, through
:meth:`hoconv.asset.Asset.sample_world`) and derives:

* ``pose (T, 4, 4)`` the object node's world transform;
* ``articulations {name: (T,)}``: the articulated part's animated local transform relative to its
  rest, ``revolute`` = signed angle about the declared axis (rad), ``prismatic`` = offset along it (m);
* ``state (T,)`` index into the package's states, -1 between states: an ``articulation`` state
  holds while every articulation value lies in the state's range; the ``motion`` states
  ``still`` / ``moving`` of a rigid object (the cup) come from the object's speed
  (:func:`motion_states`, the same detector the oracle uses on ground truth);
* ``transitions`` [(start, end, midpoint, from, to)]: the midpoint of an articulation transition
  is the time its value crosses halfway between the two states' ranges; a motion transition is
  instantaneous (start = end = midpoint = the switch);
* ``contacts`` from ``extras.hoconv.contacts`` of the object node or a ``--contacts`` JSON file
  (node targets or local points), with the target in world and object frames at the contact time (a
  contact within ``SNAP``, 1 ms, of a frame or of an earlier contact is at that time, and the last
  frame within 1 ms before the animation's end moves to the end: the times stay apart at float32);
* ``parts``: the object's meshes (every mesh node in its subtree) in their own frames and
  ``part_tf (T, P, 4, 4)`` their transforms relative to the object's frame.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoconv import so3
from hoconv.errors import InputError, PackageError, UsageError
from hoconv.hand import FINGERS

# An artist's animation is clean: a resting object's keys do not move at all, so "moving" starts
# where the object leaves rest (the knee the training's motion_segment places the package's
# transitions at), not once an ease-in has built up speed (0.03 m/s put it 1.5-2 frames late).
MOVING_SPEED = 0.002     # m/s: a rigid object faster than this is "moving"
MOVING_ANGULAR = 0.02    # rad/s
REST_HEIGHT = 0.01       # m: a still object higher than its lowest height is held in the air
MIN_STATE_FRAMES = 3     # shorter motion runs are merged into their neighbours
SNAP = 1e-3              # s: a contact this near a frame's time is at that frame


@dataclass(frozen=True)
class Contact:
    time: float
    finger: str
    frame: int               # index into the track's times
    target_world: np.ndarray  # (3,)
    target_obj: np.ndarray    # (3,) in the object's frame at that time
    label: str = ""


@dataclass(frozen=True)
class Transition:
    start: float
    end: float
    midpoint: float
    src: str
    dst: str

    def as_dict(self):
        return {"start": self.start, "end": self.end, "midpoint": self.midpoint, "from": self.src, "to": self.dst}


@dataclass(frozen=True)
class ObjectTrack:
    node: str
    object_id: str
    animation: str | None
    times: np.ndarray
    pose: np.ndarray
    articulations: dict
    state_names: tuple
    state: np.ndarray
    transitions: tuple
    contacts: tuple
    parts: list = field(default_factory=list)      # [(node name, vertices (V,3), faces (F,3))]
    part_tf: np.ndarray | None = None                # (T, P, 4, 4)

    def frame_at(self, t: float) -> int:
        return int(np.argmin(np.abs(self.times - t)))

    def state_at(self, i: int) -> str | None:
        s = int(self.state[i])
        return self.state_names[s] if s >= 0 else None


# ---------------------------------------------------------------------------------------------
def find_object_node(asset, name: str | None = None) -> tuple[str, str]:
    """(node name, object id): the node named ``name`` or the (single) tagged object node."""
    tagged = asset.tagged_objects()
    if name is not None:
        if name not in asset.node_names():
            raise UsageError(f"--object {name!r}: no such node in the asset", asset.path)
        tag = dict(tagged).get(name, {})
        return name, tag.get("object", name)
    if not tagged:
        raise InputError("no animated object: no node has extras.hoconv.object (or use --object NAME)", asset.path)
    if len(tagged) > 1:
        raise InputError(f"{len(tagged)} nodes are tagged as objects ({', '.join(n for n, _ in tagged)}); "
                         f"choose one with --object NAME", asset.path)
    return tagged[0][0], tagged[0][1]["object"]


def articulation_value(motion: np.ndarray, kind: str, axis) -> np.ndarray:
    """(T,) value of a local motion (T, 4, 4) = rest^-1 @ local: signed angle about ``axis``
    (revolute) or offset along it (prismatic)."""
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    if kind == "revolute":
        q = so3.from_matrix(motion)
        return 2.0 * np.arctan2(q[..., :3] @ axis, q[..., 3])
    if kind == "prismatic":
        return motion[..., :3, 3] @ axis
    raise PackageError(f"articulation type {kind!r} is neither revolute nor prismatic")


def motion_states(times, pose, min_frames: int = MIN_STATE_FRAMES) -> np.ndarray:
    """(T,) 1 where a rigid object moves (speed above MOVING_SPEED or MOVING_ANGULAR), else 0;
    runs shorter than ``min_frames`` are absorbed by their neighbours."""
    times = np.asarray(times, dtype=np.float64)
    T = len(times)
    if T < 2:
        return np.zeros(T, np.int64)
    dt = np.maximum(np.diff(times), 1e-9)
    v = np.linalg.norm(np.diff(pose[:, :3, 3], axis=0), axis=1) / dt
    q = so3.from_matrix(pose)
    w = so3.angle_between(q[1:], q[:-1]) / dt
    seg = ((v > MOVING_SPEED) | (w > MOVING_ANGULAR)).astype(np.int64)
    # frame i is moving if the step into it moves (frame 0 is still)
    mv = np.zeros(T, np.int64)
    mv[1:] = seg
    # remove short runs
    changed = True
    while changed:
        changed = False
        runs = _runs(mv)
        for k, (a, b, val) in enumerate(runs):
            if b - a < min_frames and len(runs) > 1:
                mv[a:b] = runs[k - 1][2] if k > 0 else runs[k + 1][2]
                changed = True
                break
    # an object that stops in the air is still held: "still" only when resting at its lowest height
    low = float(pose[:, 1, 3].min())
    for a, b, val in _runs(mv):
        if val == 0 and float(np.abs(pose[a:b, 1, 3] - low).max()) > REST_HEIGHT:
            mv[a:b] = 1
    return mv


def _runs(x) -> list[tuple[int, int, int]]:
    out, a = [], 0
    for i in range(1, len(x) + 1):
        if i == len(x) or x[i] != x[a]:
            out.append((a, i, int(x[a])))
            a = i
    return out


def articulation_states(values: dict, states: list[dict]) -> np.ndarray:
    """(T,) index of the articulation state whose ranges hold every value, else -1.

    The ranges are the values observed in the demonstration; an animation may go past the
    extremes (a display opened a little further than the demonstrator did), so the state with the
    highest range of an articulation holds every value above it and the one with the lowest
    every value below it."""
    T = len(next(iter(values.values()))) if values else 0
    out = np.full(T, -1, np.int64)
    ranges = [st.get("ranges") or {} for st in states]
    top, bottom = {}, {}
    for art in {a for r in ranges for a in r}:
        his = [(r[art][1], k) for k, r in enumerate(ranges) if art in r]
        los = [(r[art][0], k) for k, r in enumerate(ranges) if art in r]
        if len(his) > 1:
            top[art], bottom[art] = max(his)[1], min(los)[1]
    for k, rng in enumerate(ranges):
        ok = np.ones(T, bool)
        for art, (lo, hi) in rng.items():
            if art not in values:
                ok[:] = False
                break
            lo = -np.inf if bottom.get(art) == k else lo
            hi = np.inf if top.get(art) == k else hi
            ok &= (values[art] >= lo - 1e-9) & (values[art] <= hi + 1e-9)
        out[ok & (out < 0)] = k
    return out


def find_transitions(times, state, names, values=None, states=None) -> list[Transition]:
    """Transitions between consecutive distinct states (runs of -1 in between are the
    transition itself)."""
    out = []
    known = [(i, int(s)) for i, s in enumerate(state) if s >= 0]
    for (i0, s0), (i1, s1) in zip(known, known[1:]):
        if s1 == s0:
            continue
        if i1 == i0 + 1:  # instantaneous (motion states)
            mid = 0.5 * (times[i0] + times[i1])
            out.append(Transition(float(mid), float(mid), float(mid), names[s0], names[s1]))
            continue
        start, end = float(times[i0]), float(times[i1])
        mid = 0.5 * (start + end)
        if values is not None and states is not None:
            r0, r1 = states[s0].get("ranges") or {}, states[s1].get("ranges") or {}
            for art in r0:
                if art in r1 and art in values:
                    lo0, hi0 = r0[art]
                    lo1, hi1 = r1[art]
                    half = 0.5 * (hi0 + lo1) if hi0 <= lo1 else 0.5 * (lo0 + hi1)
                    seg_t, seg_v = times[i0:i1 + 1], values[art][i0:i1 + 1]
                    cross = np.flatnonzero(np.diff(np.sign(seg_v - half)) != 0)
                    if len(cross):
                        c = cross[0]
                        v0, v1 = seg_v[c] - half, seg_v[c + 1] - half
                        u = v0 / (v0 - v1) if v0 != v1 else 0.5
                        mid = float(seg_t[c] + u * (seg_t[c + 1] - seg_t[c]))
                    break
        out.append(Transition(start, end, float(mid), names[s0], names[s1]))
    return out


def load_contacts(spec) -> list[dict]:
    """Contact list from a JSON file path (``--contacts FILE``) or a list."""
    if spec is None:
        return []
    if isinstance(spec, (list, tuple)):
        return list(spec)
    p = Path(spec)
    if not p.is_file():
        raise UsageError("no such contacts file", p)
    try:
        data = json.loads(p.read_text())
    except (ValueError, UnicodeDecodeError) as e:
        raise InputError(f"contacts file is not valid JSON: {e}", p) from None
    if isinstance(data, dict):
        data = data.get("contacts", data.get("hoconv", {}).get("contacts"))
    if not isinstance(data, list):
        raise InputError("contacts file must hold a list of contacts", p)
    return data


def object_track(asset, package, *, object_name: str | None = None, contacts=None, fps: float = 30.0,
                 animation: str | None = None) -> ObjectTrack:
    """Sample the object's animation and derive states, transitions, contacts and meshes."""
    node, object_id = find_object_node(asset, object_name)
    if package is not None and package.object_id != object_id:
        raise PackageError(f"package is for object {package.object_id!r}, the asset's object is {object_id!r}",
                           package.path)
    if not asset.animation_names():
        raise InputError("the asset has no animation: animate the object first", asset.path)
    asset.check_keys()
    t0, t1 = asset.time_range(animation)
    if not (np.isfinite(t0) and np.isfinite(t1)) or t1 <= t0:
        raise InputError(f"the animation has no duration ({t0}..{t1} s)", asset.path)
    n = int(np.floor((t1 - t0) * fps + 1e-6))
    grid = t0 + np.arange(n + 1) / fps
    # the last frame at the animation's end: a frame within SNAP before it moves there
    if grid[-1] < t1 - SNAP or (len(grid) == 1 and grid[-1] < t1):
        grid = np.r_[grid, t1]
    elif grid[-1] < t1:
        grid[-1] = t1
    tag = dict(asset.tagged_objects()).get(node, {})
    raw_contacts = load_contacts(contacts) if contacts is not None else list(tag.get("contacts") or [])
    ctimes = []
    for c in raw_contacts:
        if not isinstance(c, dict) or not isinstance(c.get("time"), (int, float)) or not np.isfinite(c["time"]):
            raise InputError(f"contact {c!r} has no numeric 'time'", asset.path)
        if c["time"] < t0 - 1e-6 or c["time"] > t1 + 1e-6:
            raise InputError(f"contact at {c['time']} s is outside the animation ({t0:g}..{t1:g} s)", asset.path)
        if c.get("finger") not in FINGERS:
            raise InputError(f"contact at {c['time']} s: finger {c.get('finger')!r} is not one of {', '.join(FINGERS)}",
                             asset.path)
        ctimes.append(float(c["time"]))
    # a contact within SNAP of a frame (or of an earlier contact) is at that frame: the frame times
    # stay apart (also at the output's float32 precision)
    times = grid
    for t in sorted(ctimes):
        if np.min(np.abs(times - t)) > SNAP:
            times = np.r_[times, t]
    times = np.unique(np.round(times, 9))
    names = asset.node_names()
    root = asset.node_index(node)
    sub = asset.subtree(root)
    meshes = {i: m for i in sub if (m := asset.mesh_triangles(i)) is not None}
    mesh_nodes = list(meshes)
    arts = package.articulations if package is not None else []
    art_nodes = []
    for a in arts:
        if a.get("node") not in names:
            raise InputError(f"articulation {a.get('name')!r}: the asset has no node {a.get('node')!r}", asset.path)
        art_nodes.append(asset.node_index(a["node"]))
    par = asset.node_parents()
    apar = [int(par[i]) for i in art_nodes]
    want = [root] + mesh_nodes + art_nodes + [p for p in apar if p >= 0]
    world = asset.sample_world(want, times, animation)
    if not np.all(np.isfinite(world)):
        raise InputError("the animation has NaN or infinite keys", asset.path)
    pose = world[0]
    inv = np.linalg.inv(pose)
    part_tf = np.stack([inv @ world[1 + k] for k in range(len(mesh_nodes))], axis=1) if mesh_nodes else \
        np.zeros((len(times), 0, 4, 4))
    parts = []
    for i in mesh_nodes:
        v, f = meshes[i]
        parts.append((names[i], v, f))
    values = {}
    base = 1 + len(mesh_nodes)
    pw = {p: world[base + len(art_nodes) + k] for k, p in enumerate([p for p in apar if p >= 0])}
    for k, a in enumerate(arts):
        local = world[base + k] if apar[k] < 0 else np.linalg.inv(pw[apar[k]]) @ world[base + k]
        motion = np.linalg.inv(asset.rest_local(art_nodes[k])) @ local
        values[a["name"]] = articulation_value(motion, a.get("type"), a.get("axis", [0, 0, 1]))
    states = package.states if package is not None else []
    snames = tuple(s["name"] for s in states)
    if states and all(s.get("kind") == "motion" for s in states):
        mv = motion_states(times, pose)
        idx = {n_: k for k, n_ in enumerate(snames)}
        state = np.where(mv > 0, idx.get("moving", -1), idx.get("still", -1)).astype(np.int64)
        trans = find_transitions(times, state, snames)
    else:
        state = articulation_states(values, states) if states else np.full(len(times), -1)
        trans = find_transitions(times, state, snames, values, states)
    cs = []
    for c in raw_contacts:
        fi = int(np.argmin(np.abs(times - c["time"])))
        if "target" in c:
            tgt = c["target"]
            if tgt not in names:
                raise InputError(f"contact at {c['time']} s: no node {tgt!r}", asset.path)
            p = asset.sample_world([tgt], [times[fi]], animation)[0, 0, :3, 3]
            label = tgt
        elif "point" in c and "node" in c:
            if c["node"] not in names:
                raise InputError(f"contact at {c['time']} s: no node {c['node']!r}", asset.path)
            m = asset.sample_world([c["node"]], [times[fi]], animation)[0, 0]
            pt = np.asarray(c["point"], dtype=np.float64)
            if pt.shape != (3,) or not np.all(np.isfinite(pt)):
                raise InputError(f"contact at {c['time']} s: point must be 3 numbers", asset.path)
            p = m[:3, :3] @ pt + m[:3, 3]
            label = f"{c['node']}:{[float(x) for x in pt]}"
        else:
            raise InputError(f"contact at {c['time']} s needs 'target' or 'point' + 'node'", asset.path)
        po = inv[fi, :3, :3] @ p + inv[fi, :3, 3]
        cs.append(Contact(float(times[fi]), c["finger"], fi, p, po, label))
    cs.sort(key=lambda c: (c.time, FINGERS.index(c.finger)))
    for a, b in zip(cs, cs[1:]):
        if a.frame == b.frame and a.finger == b.finger:
            raise InputError(f"contacts at {a.time:g} s: the {a.finger} has two targets at once ({a.label}, {b.label})",
                             asset.path)
    return ObjectTrack(node, object_id, animation, times, pose, values, snames, state, tuple(trans), tuple(cs),
                       parts, part_tf)
