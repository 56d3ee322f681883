"""keyposes pass (paper IV-C, issue 5 item 2): the hand key frames of the animation.

(a) **Contact key poses**: for each artist contact (``time``, ``finger``, target), the hand pose
whose ``*_tip`` joint reaches the target (within ``tip_tolerance``, 1 mm), that stays close to
the hand poses observed in the object's state at that time and whose skin does not enter the
object's mesh (the artist's mesh from the asset, posed at that time). The paper runs belief
propagation on the hand graph; here Levenberg-Marquardt solves on the 26 DOFs do the same job
(:func:`geometry.solve_pose`), built to be deterministic and well conditioned (the same pose,
within float noise, for the same animation written to glTF, USD or FBX):

* one warm start (also the prior): the observed poses blended by how near their tip lies to the
  target (:func:`warm_start`, continuous in the target: no jump when two swap order);
* in this pass, in the demonstrator's anatomy, tip and prior only (smooth); on the output rig
  (retarget pass) two stages: tip + pad flat against the surface normal at the target + prior
  without the object (lifts a finger that crosses a thin part back to the target's side), then
  the same with the skin kept out of the object (its distance linearised with its exact
  gradient) in ``CONTACT_STEPS`` short steps, each with prior weights ``CONTACT_PRIOR_WEIGHT``
  (30 times the default) towards the previous step's pose: one solve with the default weights
  ended anywhere along a flat valley, and float noise of the input (the phone from glTF or USD)
  moved it by 11 mm; the steps bring that to 0.2 mm. A press following another with the same
  finger (fingers, for a pinch) in the same state also starts from that one's pose.

Contacts of several fingers at the same frame (a pinch) are one key pose with every fingertip on
its target (:func:`contact_groups`; the object track refuses one finger with two targets at once).
An unreachable contact is an error, or with ``allow_unreachable`` a warning keeping the best pose.

(b) **Transition key frames**: each object transition of the animation is matched with the
package's transition between the same states; the observed hand interval (with the reach before
it and the withdrawal after it that the package stores with it) is placed around the
animation's own transition midpoint at the package's offsets, stretched by the ratio of the
animation's transition duration to the observed one: exactly over the observed transition's
duration centred on its midpoint (while the object moves the hand drives it: a transition played
ten times slower is followed ten times slower), within ``min_stretch`` .. ``max_stretch`` before
and after that (``stretch`` = 1 keeps the offsets exactly),
giving a segment (the replay, refined by the blend pass) with key frames at its start and end.
The artist's contacts inside the placed replay but outside the object's own transition (while
the object moves the hand is busy with it) cut it (:func:`cut_at_contacts`): the first one after
the transition ends it (the hand's next business), and the last one before the transition that
the replay is not itself doing (its tip farther than ``segment_seed_reach`` from the target: the
phone's last key press just before the hand goes for the display) starts it (the
demonstrator's reach from elsewhere before it is dropped); that contact's key is then the
segment's start or end key. A press the replay does before the transition (a camera's button,
which starts it) stays inside it. A segment that covers fewer than two frames of the animation,
or is shorter than ``min_replay`` (0.1 s: a replay cut down to a frame or two, which would jump
from the contact's pose to its own), is dropped (the contacts' keys remain).

The end key of a segment is the pose the blend pass steers to (equation (3)'s Theta_1): the start
pose of the next segment when no contact key lies in between, else the replay's own end pose.

Options (defaults): ``tip_tolerance`` 0.001 m, ``clearance`` 0.0002 m, ``min_stretch`` 0.25,
``max_stretch`` 4.0, ``allow_unreachable`` False, ``max_wrist_move`` 0.06 m, ``smooth_replay`` 1
(passes of a [1, 2, 1] / 4 filter over the observed transition: tracking jitter is not replayed;
up to 4 more while a finger angle turns faster than ``max_replay_rate`` 5 rad/s),
``hold_smooth`` 1.0 s, ``hold_speed`` 0.08 m/s and ``hold_turn`` 1.0 rad/s (:func:`hold_wrist`:
while the observed wrist moves and turns slower than that in the object's frame the hand is
holding it, and the tracker's wander of the wrist, up to 7 mm and 0.6 rad/s on the bundled
captures where the true wrist moves 2 mm, is low-passed over that many seconds; reaches and turns
are replayed as observed), ``min_replay`` 0.1 s,
``max_replay_turn`` 15 rad/s and ``max_replay_speed`` 2 m/s: an observed transition whose wrist
turns or moves faster than that in the object's frame (a hand does not; the object's pose was
mis-registered, e.g. a cup's yaw spinning in the fit) is not replayed (a warning; the hand holds
its pose as when the package has no such transition), ``segment_seed_reach`` 0.03 m (a contact
inside a replayed transition starts from the replay's pose there only if its tip lies that near
the target; else from the state's observed poses).
"""
from __future__ import annotations

import numpy as np

from hoconv import so3
from hoconv.errors import InputError
from hoconv.hand import JOINT_INDEX

from . import geometry as geo
from .state import Key, Segment, SynthState, replace

DEFAULTS = {"tip_tolerance": 0.001, "clearance": 0.0002, "min_stretch": 0.25, "max_stretch": 4.0,
            "allow_unreachable": False, "max_wrist_move": 0.06, "smooth_replay": 1,
            "max_replay_turn": 15.0, "max_replay_speed": 2.0, "max_replay_rate": 5.0, "segment_seed_reach": 0.03,
            "hold_smooth": 1.0, "hold_speed": 0.08, "hold_turn": 1.0, "min_replay": 0.1}


#: the contact solve's skin stage: steps, and prior weights towards the previous step (module doc)
CONTACT_STEPS = 4
CONTACT_PRIOR_WEIGHT = 30.0 * geo.PRIOR_WEIGHT


def state_prior(package, state: str | None):
    """(angles (N, 20), wrist (N, 4, 4), joints (N, 26, 3)) observed in ``state`` (all states
    pooled if it has none)."""
    a = package.arrays
    names = [s["name"] for s in package.states]
    order = ([state] if state in names else []) + [n for n in names if n != state]
    for n in order:
        if f"prior/{n}/angles" in a and len(a[f"prior/{n}/angles"]):
            if n == state:
                return a[f"prior/{n}/angles"], a[f"prior/{n}/wrist"], a[f"prior/{n}/joints"]
            break
    ang = [a[f"prior/{n}/angles"] for n in names if f"prior/{n}/angles" in a]
    if not ang or not sum(len(x) for x in ang):
        raise InputError("the package holds no observed hand poses (prior/<state>/*)", package.path)
    return (np.concatenate(ang), np.concatenate([a[f"prior/{n}/wrist"] for n in names if f"prior/{n}/angles" in a]),
            np.concatenate([a[f"prior/{n}/joints"] for n in names if f"prior/{n}/angles" in a]))


def medoid_pose(package, state, ref) -> np.ndarray:
    """The most typical observed pose of ``state`` (closest to the mean joint positions)."""
    ang, wr, jn = state_prior(package, state)
    mean = jn.mean(axis=0)
    i = int(np.argmin(np.linalg.norm(jn - mean, axis=2).mean(axis=1)))
    return geo.make_pose(wr[i], ang[i], ref)


def _nearest_state(track, frame: int):
    s = track.state
    if s[frame] >= 0:
        return track.state_names[s[frame]]
    known = np.flatnonzero(s >= 0)
    if not len(known):
        return None
    return track.state_names[s[known[np.argmin(np.abs(known - frame))]]]


def warm_start(package, state_name, contact, ref, sigma: float = 0.005, k: int = 8) -> np.ndarray:
    """The contact solve's unique starting pose (and prior): the observed pose of the state whose
    ``*_tip`` lies nearest the target, blended with the others by the weights
    ``exp(-(d^2 - d_min^2) / sigma^2)`` (``d`` their tips' distances to the target): as sharp as
    the nearest pose when one is clearly nearest, and varying continuously with the target (no
    jump when two observed poses swap order, as float-level changes of the input can make them)."""
    ang, wr, jn = state_prior(package, state_name)
    group = as_group(contact)
    if len(group) == 1:
        d = np.linalg.norm(jn[:, JOINT_INDEX[f"{group[0].finger}_tip"]] - group[0].target_obj, axis=1)
    else:   # several fingertips: the root of their summed squared distances
        d = np.sqrt(sum(np.sum((jn[:, JOINT_INDEX[f"{c.finger}_tip"]] - c.target_obj) ** 2, axis=1) for c in group))
    sel = np.argsort(d, kind="stable")[:k]
    w = np.exp(-(d[sel] ** 2 - d[sel[0]] ** 2) / sigma ** 2)
    w = w / w.sum()
    q = so3.from_matrix(wr[sel][:, :3, :3])
    q = q * np.where(np.sum(q * q[:1], axis=1) < 0, -1.0, 1.0)[:, None]
    qm = so3.normalize((w[:, None] * q).sum(0))
    wrist = np.eye(4)
    wrist[:3, :3] = so3.to_matrix(qm)
    wrist[:3, 3] = (w[:, None] * wr[sel][:, :3, 3]).sum(0)
    return geo.make_pose(wrist, (w[:, None] * ang[sel]).sum(0), ref)


def _pose_at(times, poses, t) -> np.ndarray:
    """(26,) poses (M, 26) at ``times`` (M,) linearly interpolated at time ``t``."""
    return np.array([np.interp(t, times, poses[:, d]) for d in range(poses.shape[1])])


def _segment_pose(seg, t) -> np.ndarray:
    return _pose_at(seg.times, seg.poses, t)


def wrist_speed(times, wrist) -> tuple[float, float]:
    """(largest angular speed rad/s, largest speed m/s) of observed wrist transforms (M, 4, 4) in
    the object's frame at ``times`` (M,)."""
    times = np.asarray(times, dtype=np.float64)
    w = np.asarray(wrist, dtype=np.float64)
    if len(times) < 2:
        return 0.0, 0.0
    dt = np.maximum(np.diff(times), 1e-6)
    q = so3.from_matrix(w[:, :3, :3])
    turn = so3.angle_between(q[1:], q[:-1]) / dt
    move = np.linalg.norm(np.diff(w[:, :3, 3], axis=0), axis=1) / dt
    return float(turn.max()), float(move.max())


def smooth_replay(poses, passes: int) -> np.ndarray:
    """Observed poses (M, 26) low-passed along time by ``passes`` passes of the binomial filter
    [1, 2, 1] / 4 (ends replicated): the tracker's frame-to-frame jitter would otherwise be
    replayed as pops."""
    out = np.asarray(poses, dtype=np.float64)
    for _ in range(max(0, passes)):
        if len(out) < 3:
            break
        p = np.concatenate([out[:1], out, out[-1:]])
        out = 0.25 * p[:-2] + 0.5 * p[1:-1] + 0.25 * p[2:]
    return out


def hold_wrist(times, poses, sigma: float, speed: float, turn: float = 1.0, ramp: float = 0.1) -> np.ndarray:
    """Observed poses (M, 26) at ``times`` (M,, increasing) with the wrist's tracking wander
    removed where the hand holds the object. While the wrist (pose[:6], the object's frame) moves
    slower than ``speed`` (m/s) and turns slower than ``turn`` (rad/s; both Gaussian-smoothed over
    1.5 frames, with two frames' margin around faster ones) the hand is taken to hold the object,
    its wrist rigid in the object's frame up to what the tracker adds, so the wrist's 6 components
    are low-passed there (Gaussian, ``sigma`` seconds, within each such run only: a reach between
    two holds is not smeared into them). Elsewhere (a reach, a withdrawal, a turn of the hand) the
    observed wrist is kept. Each hold run blends in from its ends over ``ramp`` seconds (the
    filtered wrist's weight rises linearly from the observed frame next to it), so no frame
    jumps between the two. The finger angles are not touched. ``sigma`` 0 keeps the poses."""
    out = np.array(poses, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if sigma <= 0 or len(out) < 4 or np.any(np.diff(times) <= 0):
        return out
    dt = float(np.median(np.diff(times)))
    move = np.linalg.norm(np.gradient(_gaussian(out[:, :3], 1.5), times, axis=0), axis=1) > speed
    move |= np.linalg.norm(np.gradient(_gaussian(out[:, 3:6], 1.5), times, axis=0), axis=1) > turn
    hold = np.convolve(move.astype(np.float64), np.ones(5))[2:-2] == 0      # two frames' margin
    if not hold.any():
        return out
    low = out[:, :6].copy()
    d = np.diff(np.r_[0, hold.astype(np.int8), 0])
    for a, b in zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1)):
        if b - a >= 2:
            low[a:b] = _gaussian(out[a:b, :6], sigma / dt)
    # the filtered wrist's weight: (frames to the nearest observed one) / (ramp frames + 1), <= 1
    r = max(int(round(ramp / dt)), 0)
    kept = np.flatnonzero(~hold)
    if len(kept):
        i = np.arange(len(out))
        k = np.clip(np.searchsorted(kept, i), 1, len(kept)) - 1
        near = np.minimum(np.abs(i - kept[k]), np.abs(i - kept[np.minimum(k + 1, len(kept) - 1)]))
        w = np.clip(near / (r + 1.0), 0.0, 1.0)
    else:
        w = np.ones(len(out))
    out[:, :6] = w[:, None] * low + (1.0 - w[:, None]) * out[:, :6]
    return out


def _gaussian(x, sigma: float) -> np.ndarray:
    """(T, D) ``x`` Gaussian-filtered along time (sigma in rows, 4 sigma wide, ends repeated):
    numpy only (scipy.ndimage's import alone costs 0.2 s of a conversion's start)."""
    x = np.asarray(x, dtype=np.float64)
    r = int(4.0 * sigma + 0.5)
    if r < 1 or len(x) < 2:
        return x.copy()
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    xp = np.pad(x, ((r, r), (0, 0)), mode="edge")
    return np.lib.stride_tricks.sliding_window_view(xp, 2 * r + 1, axis=0) @ k


def as_group(contact) -> tuple:
    """A contact or a group of them (list / tuple) as a tuple."""
    return tuple(contact) if isinstance(contact, (list, tuple)) else (contact,)


def contact_groups(contacts) -> list[tuple]:
    """The track's contacts (sorted by time) grouped by frame: the fingers that touch at the same
    time (a pinch) get one key pose with every fingertip on its target."""
    from hoconv.hand import FINGERS
    out = []
    for c in sorted(contacts, key=lambda c: (c.frame, FINGERS.index(c.finger))):
        if out and out[-1][0].frame == c.frame:
            out[-1] = out[-1] + (c,)
        else:
            out.append((c,))
    return out


def replay_does(state: SynthState, times, poses, contact, reach: float) -> bool:
    """Whether a replay (``times (M,)``, ``poses (M, 26)`` in the current anatomy) is doing
    ``contact``: its ``*_tip`` lies within ``reach`` of the target at the contact's time."""
    sp = _pose_at(times, poses, contact.time)
    tip = JOINT_INDEX[f"{contact.finger}_tip"]
    return bool(np.linalg.norm(geo.joint_world(state.hand, sp[None], state.ref)[0, tip, :3, 3] - contact.target_obj) <= reach)


def cut_at_contacts(placed, poses, start: float, end: float, contact_times) -> tuple[np.ndarray, np.ndarray]:
    """A placed replay (times (M,), poses (M, 26)) cut at the artist's contacts inside it but
    outside the object's transition ``[start, end]`` (while the object moves the hand is busy
    with it): the last contact before ``start`` is where the hand's earlier business ends, so the
    replay starts there (the demonstrator's reach from elsewhere before it is dropped; the hand
    comes from the contact), and the first contact after ``end`` ends it. The cut ends are the
    replay interpolated at the contact times."""
    placed = np.asarray(placed, dtype=np.float64)
    before = [float(t) for t in contact_times if placed[0] + 1e-9 < t < start - 1e-9]
    after = [float(t) for t in contact_times if end + 1e-9 < t < placed[-1] - 1e-9]
    if not before and not after:
        return placed, poses
    lo = max(before) if before else float(placed[0])
    hi = min(after) if after else float(placed[-1])
    keep = (placed > lo + 1e-9) & (placed < hi - 1e-9)
    t = np.concatenate([[lo], placed[keep], [hi]])
    return t, np.concatenate([_pose_at(placed, poses, lo)[None], poses[keep], _pose_at(placed, poses, hi)[None]])


def place_segments(state: SynthState, opts: dict) -> list[Segment]:
    pkg, track = state.package, state.track
    t0, t1 = float(track.times[0]), float(track.times[-1])
    segs, warnings = [], []
    for tr in track.transitions:
        cands = [(k, t) for k, t in enumerate(pkg.transitions) if t.get("from") == tr.src and t.get("to") == tr.dst]
        if not cands:
            warnings.append(f"no observed hand transition {tr.src} -> {tr.dst} in the package; the hand holds its pose")
            continue
        dur = tr.end - tr.start
        k, pt = min(cands, key=lambda c: abs(float(c[1].get("duration", 0.0)) - dur))
        obs = float(pt.get("duration", 0.0))
        raw = dur / obs if obs > 1e-6 and dur > 1e-6 else 1.0
        s = float(np.clip(raw, opts["min_stretch"], opts["max_stretch"]))
        a = pkg.arrays
        if f"transition/{k}/times" not in a:
            warnings.append(f"package transition {k} has no observed hand arrays")
            continue
        rel = np.asarray(a[f"transition/{k}/times"], np.float64)
        # the whole observed hand transition: its hand intervals and, where the package holds them,
        # the reach before and the withdrawal after (stored around the intervals)
        hi = pt.get("hand_intervals") or []
        lo_r = min([h["start"] for h in hi] + [float(rel[0])])
        hi_r = max([h["end"] for h in hi] + [float(rel[-1])])
        sel = (rel >= lo_r - 1e-9) & (rel <= hi_r + 1e-9)
        if sel.sum() < 2:
            continue
        speed = wrist_speed(rel[sel], a[f"transition/{k}/wrist"][sel])
        if speed[0] > opts["max_replay_turn"] or speed[1] > opts["max_replay_speed"]:
            warnings.append(f"package transition {k} ({tr.src} -> {tr.dst}): the observed wrist moves implausibly fast "
                            f"in the object's frame ({speed[0]:.0f} rad/s, {speed[1]:.1f} m/s: a mis-registered object "
                            f"pose); not replayed, the hand holds its pose")
            continue
        # the object's own transition (the hand drives it) to the animation's timing exactly, the
        # hand's motion before and after it stretched within min_stretch .. max_stretch
        r, half = rel[sel], 0.5 * obs
        placed = tr.midpoint + np.where(np.abs(r) <= half, raw * r, np.sign(r) * (raw - s) * half + s * r)
        poses = geo.make_pose(a[f"transition/{k}/wrist"][sel], a[f"transition/{k}/angles"][sel], state.ref)
        poses[:, 3:6] = geo.continuous_rotvec(poses[:, 3:6])
        passes = int(opts.get("smooth_replay", 0) or 0)
        poses = smooth_replay(poses, passes)
        # a tracker's jump in a finger angle (e.g. a thumb snapping 40 degrees in one frame) is
        # low-passed further, up to 4 more passes, until no angle turns faster than max_replay_rate
        # (none with smoothing off)
        for _ in range(4 if passes > 0 else 0):
            rate = np.abs(np.diff(poses[:, 6:], axis=0)).max(axis=1) / np.maximum(np.diff(rel[sel]), 1e-6)
            if not len(rate) or rate.max() <= opts["max_replay_rate"]:
                break
            poses = smooth_replay(poses, 1)
        poses = hold_wrist(rel[sel], poses, float(opts["hold_smooth"]), float(opts["hold_speed"]),
                           float(opts["hold_turn"]))
        inside = (placed >= t0 - 1e-9) & (placed <= t1 + 1e-9)
        if inside.sum() < 2:
            warnings.append(f"transition {tr.src} -> {tr.dst} at {tr.midpoint:.2f} s: its hand interval lies outside the animation")
            continue
        placed, poses = placed[inside], poses[inside]
        # (before the object's transition only at the contacts the replay is not itself doing: a
        # press that makes the transition, like a camera's button, stays inside it)
        cut = [c.time for c in track.contacts if placed[0] < c.time < placed[-1]
               and (c.time > tr.end or not replay_does(state, placed, poses, c, opts["segment_seed_reach"]))]
        placed, poses = cut_at_contacts(placed, poses, tr.start, tr.end, cut)
        segs.append(Segment(float(placed[0]), float(placed[-1]), placed, poses, poses[-1].copy(),
                            {"index": k, "from": tr.src, "to": tr.dst, "midpoint": tr.midpoint, "stretch": s,
                             "offsets": [float(lo_r), float(hi_r)]}))
    times = np.asarray(track.times)

    def long_enough(g) -> bool:
        # (a replay cut to a few frames would jump from the contact's pose to the replay's in one:
        # left out, the hand holds its pose as when the package has no such transition)
        return np.count_nonzero((times >= g.start - 1e-9) & (times <= g.end + 1e-9)) >= 2 \
            and g.end - g.start >= float(opts["min_replay"]) - 1e-9

    segs = sorted((g for g in segs if long_enough(g)), key=lambda g: g.start)
    # no overlaps: a later segment starts where the earlier one is cut
    out = []
    for g in segs:
        if out and g.start < out[-1].end:
            p = out[-1]
            keep = p.times < g.start
            if keep.sum() >= 2:
                out[-1] = replace(p, end=float(p.times[keep][-1]), times=p.times[keep], poses=p.poses[keep],
                                  theta1=p.poses[keep][-1].copy())
            else:
                out.pop()
        out.append(g)
    out = [g for g in out if long_enough(g)]      # (and once more after the cuts)
    return out, warnings


def solve_contact(state: SynthState, hand, contact, seeds, opts, surface, sdf, prior_pose=None):
    """Best pose (26,) for ``contact`` (one, or a group at one frame: every fingertip on its
    target) from several seed poses; (pose, info).

    On a rig with a skin each seed is solved in two stages: (1) a smooth problem without the
    object (tip on the target, the finger pad turned flat against the surface normal there, close
    to the seed), which lifts a finger that crosses a thin part back to the target's side, then
    (2) the same with the skin kept out of the object. A skeleton-only hand (the demonstrator)
    has no pad normal and goes straight to stage (2); if that misses the target, a stage with the
    tip given priority follows."""
    group = as_group(contact)
    tips = {JOINT_INDEX[f"{c.finger}_tip"]: c.target_obj for c in group}
    excl = tuple(tips)
    part_tf = state.track.part_tf[group[0].frame] if sdf is not None else None
    normals = None
    if sdf is not None and len(hand.vertices) and np.any(hand.tip_normals):
        normals = {JOINT_INDEX[f"{c.finger}_tip"]: geo.surface_normal(sdf, c.target_obj, part_tf) for c in group}
    best = None
    for seed in seeds[:2]:
        prior = seed if prior_pose is None else prior_pose
        x = seed
        if normals is not None:
            x, _ = geo.solve_pose(hand, seed, state.ref, tips=tips, prior=prior,
                                  normals=normals, iters=opts.get("iterations", 15))
        # with the object: the skin kept out in short well-conditioned steps, each pulled towards
        # the last (continuous in the input, like the clearing solve); without: one solve
        stepped = sdf is not None and CONTACT_STEPS > 0
        for _step in range(CONTACT_STEPS if stepped else 1):
            x, info = geo.solve_pose(hand, x, state.ref, tips=tips, prior=x if stepped else prior,
                                     sdf=sdf, part_tf=part_tf, surface=surface, clearance=opts["clearance"],
                                     exclude_from_pen=excl, normals=normals, iters=opts.get("iterations", 15),
                                     prior_weight=CONTACT_PRIOR_WEIGHT if stepped else None)
        if info["tip_error"] > opts["tip_tolerance"] * 0.5:
            x, info = geo.solve_pose(hand, x, state.ref, tips=tips, prior=prior, sdf=sdf,
                                     part_tf=part_tf, surface=surface, clearance=opts["clearance"],
                                     exclude_from_pen=excl, normals=normals, iters=10, tip_weight=3000.0)
        info["wrist_move"] = float(np.linalg.norm(x[:3] - seed[:3]))
        score = max(info["tip_error"] - opts["tip_tolerance"] * 0.5, 0.0) * 1e3 + info["penetration"] * 1e2 \
            + info["cost"] * 1e-6
        if best is None or score < best[2] - 1e-9:
            best = (x, info, score)
        if info["tip_error"] <= opts["tip_tolerance"] * 0.5 and info["penetration"] <= 0.0005:
            break
    return best[0], best[1]


def contact_seeds(state: SynthState, segs, contact, state_name, opts) -> list[np.ndarray]:
    """Starting poses (26,) of a contact solve, best first: the pose of a replayed transition at
    the contact's time if the contact lies inside one and the replay is doing that contact (its
    tip within ``segment_seed_reach`` of the target), then the state's observed poses
    (:func:`warm_start`). A press just before a replayed reach for another part (the phone's last
    key before the hand goes for the display: its replay pose 82 mm from the key, the hand in the
    phone) starts from the observed poses alone."""
    group = as_group(contact)
    t = group[0].time
    seeds = [warm_start(state.package, state_name, contact, state.ref)]
    for g in segs:
        if g.start <= t <= g.end and all(replay_does(state, g.times, g.poses, c, opts["segment_seed_reach"])
                                         for c in group):
            seeds.insert(0, _segment_pose(g, t))
    return seeds


def check_reach(contact, info, opts, warnings: list, path=None):
    """Unreachable: the tip misses the target by more than ``tip_tolerance``, or reaching it
    moves the wrist more than ``max_wrist_move`` from every observed pose of that state."""
    move = info.get("wrist_move", 0.0)
    limit = opts.get("max_wrist_move", DEFAULTS["max_wrist_move"])
    if info["tip_error"] > opts["tip_tolerance"] or move > limit:
        why = (f"the best pose misses it by {info['tip_error'] * 1000:.1f} mm" if info["tip_error"] > opts["tip_tolerance"]
               else f"the wrist would have to leave the observed poses by {move * 100:.0f} cm")
        msg = f"contact at {contact.time:g} s ({contact.finger} on {contact.label}) is unreachable by the hand: {why}"
        if not opts["allow_unreachable"]:
            raise InputError(msg + " (use --allow-unreachable to keep the best pose)", path)
        warnings.append(msg)


def keyposes(**options):
    opts = {**DEFAULTS, **{k: v for k, v in options.items() if k in DEFAULTS and v is not None}}

    def keyposes_pass(state: SynthState) -> SynthState:
        track, pkg = state.track, state.package
        segs, warnings = place_segments(state, opts)
        keys = []
        # (a segment cut at a contact (cut_at_contacts) starts or ends with that contact's key)
        at_contact = {round(c.time, 9) for c in track.contacts}
        for g in segs:
            if round(g.start, 9) not in at_contact:
                keys.append(Key(g.start, "transition_start", g.poses[0].copy(), {"segment": g.transition}))
        # contact key poses, in the demonstrator's anatomy
        sdf = state.options.get("_sdf")
        surface = geo.HandSurface(state.hand)
        for group in contact_groups(track.contacts):
            c = group[0]
            st = _nearest_state(track, c.frame)
            seeds = contact_seeds(state, segs, group, st, opts)
            # in the demonstrator's anatomy the smooth part only (tip on the target, close to the
            # observed poses): the skin is kept out of the object on the output rig (retarget pass)
            x, info = solve_contact(state, state.hand, group, seeds[:1], opts, surface, None)
            # the wrist's excursion is checked here (anatomy-independent); the tip error after
            # retargeting, on the output hand
            check_reach(c, {"tip_error": 0.0, "wrist_move": info["wrist_move"]}, opts, warnings,
                        state.options.get("_path"))
            kinfo = {"finger": c.finger, "target": c.target_obj.tolist(), "label": c.label, "frame": c.frame,
                     "state": st, "demonstrator_tip_error": info["tip_error"]}
            if len(group) > 1:   # several fingers at once (a pinch): one key pose for all of them
                kinfo["fingers"] = [cc.finger for cc in group]
            keys.append(Key(c.time, "contact", x, kinfo))
        # segment ends: Theta_1 = start of the next segment unless a contact key comes first
        keys.sort(key=lambda k: (k.time, k.kind))
        out_segs = []
        for g in segs:
            nxt = [k for k in keys if k.time >= g.end - 1e-9 and k.kind in ("contact", "transition_start")
                   and not (k.kind == "transition_start" and abs(k.time - g.start) < 1e-9)]
            theta1 = g.poses[-1].copy()
            if nxt and nxt[0].kind == "transition_start":
                theta1 = nxt[0].pose.copy()
            out_segs.append(replace(g, theta1=theta1))
            if round(g.end, 9) not in at_contact:
                keys.append(Key(g.end, "transition_end", theta1, {"segment": g.transition}))
        if not segs and not any(abs(k.time - track.times[0]) < 1e-9 for k in keys):
            st = _nearest_state(track, 0)
            keys.append(Key(float(track.times[0]), "state", medoid_pose(pkg, st, state.ref), {"state": st}))
        keys.sort(key=lambda k: (k.time, k.kind))
        return replace(state, keys=tuple(keys), segments=tuple(out_segs), warnings=state.warnings + tuple(warnings))

    keyposes_pass.__name__ = "keyposes"
    return keyposes_pass


keyposes.name = "keyposes"
keyposes.defaults = DEFAULTS
