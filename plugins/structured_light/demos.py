"""Scripted demonstrations: the demonstrator manipulating a bundled object, frame by frame.

Each demo is a timeline of phases with seeded natural variation (phase durations, pauses, a slow
drift and a tremor of the held object, small finger pose offsets). Poses come from inverse
kinematics on the demonstrator's kinematics, so contact is real:

* holding fingers are curled along a synergy until their surface touches the object
  (:func:`contact.close_finger`), and the palm is seated against it (:func:`contact.seat_palm`);
  a held object moves with the hand (object pose = wrist pose x fixed grip);
* a pressing or pushing fingertip is solved per frame so its ``*_tip`` joint lies on the target
  (key site, button top, display edge) as that target moves with its articulation.

``Demo.frame(i)`` evaluates frame ``i`` lazily (IK only for that frame), so recording streams and
``--frames N`` is cheap. World frame: metres, +Y up, the table top is y = 0, the demonstrator sits
at -Z facing the sensor at +Z.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hoconv import so3
from hoconv.hand import FINGERS, JOINT_INDEX
from hoconv_plugins.objects import get_object
from hoconv_plugins.objects.objects import KEY_NODE, PHONE_OPEN

from .contact import FingerSkin, ObjectSDF, close_finger, resolve_tips, seat_palm, solve_finger_clear
from .demonstrator import demonstrator, finger_dofs, solve_finger

FPS = 30.0


@dataclass(frozen=True)
class FrameState:
    """One frame of a demonstration (world frame). ``wrist (4, 4)``, ``angles (20,)`` in
    ``hoconv.hand.dof_layout`` order, ``object_pose (4, 4)``, ``articulations`` {name: value},
    ``contacts``: ((finger, target name, kind), ...) with kind "press" | "push" | "hold"."""

    index: int
    time: float
    wrist: np.ndarray
    angles: np.ndarray
    object_pose: np.ndarray
    articulations: dict
    state: str
    contacts: tuple = ()
    phase: str = ""


def minjerk(s):
    s = np.clip(s, 0.0, 1.0)
    return s * s * s * (10 - 15 * s + 6 * s * s)


def pose_lerp(a, b, s) -> np.ndarray:
    """(4, 4) interpolation of rigid transforms: lerp translation, slerp rotation."""
    ta, qa, _ = so3.decompose(a)
    tb, qb, _ = so3.decompose(b)
    return so3.compose(ta + (tb - ta) * s, so3.slerp(qa, qb, s))


def _T(t=(0, 0, 0), R=None) -> np.ndarray:
    m = np.eye(4)
    if R is not None:
        m[:3, :3] = R
    m[:3, 3] = t
    return m


def _rot(axis, angle) -> np.ndarray:
    return so3.to_matrix(so3.from_axis_angle(axis, angle))


class Timeline:
    """Named phases with durations; ``locate(t)`` -> (phase name, local fraction 0..1, index)."""

    def __init__(self):
        self.phases: list[tuple[str, float, float, dict]] = []
        self.end = 0.0

    def add(self, name: str, duration: float, **data):
        self.phases.append((name, self.end, duration, data))
        self.end += duration

    def locate(self, t: float):
        for k, (name, start, dur, data) in enumerate(self.phases):
            if t < start + dur or k == len(self.phases) - 1:
                return name, float(np.clip((t - start) / dur, 0, 1)) if dur > 0 else 1.0, k, data
        raise AssertionError


class Tremor:
    """Smooth seeded hand drift + tremor: translation (m) and small rotation (rad) over time."""

    def __init__(self, rng, amp_t=0.003, amp_r=0.012):
        self.freq = rng.uniform(0.25, 1.3, size=(6, 3))
        self.phase = rng.uniform(0, 2 * np.pi, size=(6, 3))
        self.amp = np.array([amp_t] * 3 + [amp_r] * 3)[:, None] * rng.uniform(0.4, 1.0, size=(6, 3))

    def __call__(self, t) -> np.ndarray:
        v = (self.amp * np.sin(2 * np.pi * self.freq * t + self.phase)).sum(axis=1) / 3.0
        return _T(v[:3], _rot(v[3:] / max(np.linalg.norm(v[3:]), 1e-12), np.linalg.norm(v[3:])))


class Demo:
    """Base class. Subclasses fill ``self.timeline`` and implement :meth:`_evaluate`."""

    object_id = ""
    name = ""
    description = ""
    #: where the sensor stands for this demonstration (SensorParams fields, e.g. camera_position):
    #: the recording set-up, chosen so that the fingers doing the work are in view; ``--sensor``
    #: overrides it
    sensor_view: dict = {}

    def __init__(self, seed: int = 0, fps: float = FPS):
        self.seed = int(seed)
        self.fps = float(fps)
        self.rng = np.random.default_rng([self.seed, 0x5EED])
        self.hand = demonstrator()
        self.obj = get_object(self.object_id)
        self.sdf = ObjectSDF(self.obj)
        self.timeline = Timeline()
        self._build()

    @property
    def n_frames(self) -> int:
        return max(1, int(np.floor(self.timeline.end * self.fps)) + 1)

    def frame(self, i: int) -> FrameState:
        t = i / self.fps
        name, s, k, data = self.timeline.locate(t)
        f = self._evaluate(i, t, name, s, data)
        keep = tuple(c[0] for c in f.contacts if c[2] in ("press", "push"))
        ang = resolve_tips(self.hand, self.sdf, f.wrist, f.angles, f.object_pose, f.articulations, keep=keep)
        return FrameState(f.index, f.time, f.wrist, ang, f.object_pose, f.articulations, f.state,
                          f.contacts, f.phase)

    def _jit(self, base: float, rel: float = 0.15) -> float:
        return float(base * self.rng.uniform(1 - rel, 1 + rel))

    # helpers shared by the demos ----------------------------------------------------------------
    def _grip(self, wrist_rel, angles, fingers, values, clearance=0.0003, seat=True):
        """Seat the palm and close ``fingers`` on the object at identity pose: (wrist_rel, angles)."""
        pose = np.eye(4)
        if seat:
            first = values[0] if isinstance(values, list) else values
            wrist_rel = seat_palm(self.hand, self.sdf, wrist_rel, angles, pose, first)
        for f in fingers:
            angles, _, _ = close_finger(self.hand, self.sdf, wrist_rel, angles, f, pose, values,
                                        clearance=clearance)
        return wrist_rel, angles

    def _touching(self, wrist, angles, pose, values=None, tol=0.001) -> tuple:
        """Fingers whose surface is within ``tol`` of the object."""
        from .contact import finger_vertices
        jw = self.hand.pose(wrist, angles)
        return tuple(f for f in FINGERS
                     if float(self.sdf(finger_vertices(self.hand, jw, f), pose, values).min()) < tol)

    def _press(self, wrist, angles, finger, point, normal, lift=0.0):
        """Angles with ``finger``'s tip at ``point + lift * normal`` (world), pad against normal."""
        target = np.asarray(point) + lift * np.asarray(normal)
        a, _ = solve_finger(self.hand, wrist, angles, finger, target, normal)
        a, r = solve_finger(self.hand, wrist, a, finger, target, None, prior_weight=1e-4)
        return a

    def state_name(self, values: dict, moving: bool = False) -> str:
        if self.obj.state_values:
            best, bd = None, np.inf
            for s, vals in self.obj.state_values.items():
                d = sum(abs(values.get(k, 0.0) - v) for k, v in vals.items())
                if d < bd:
                    best, bd = s, d
            return best
        return "moving" if moving else "still"


# ---------------------------------------------------------------------------------------------
# phone: open-dial-close
# ---------------------------------------------------------------------------------------------
#: dialling grip: wrist in the phone frame. A one-handed flip-phone grip: the palm stands against
#: the phone's right (+x) side edge, the index..little fingers curl under its back, the thumb's root
#: sits beside the side edge above the back so the thumb comes over the keypad. Found by optimising
#: the wrist jointly with collision-free thumb poses on every key (tip on the key and 9 mm above
#: it), on the display edge over the first push and on the open display (after the regrip), with
#: the thumb's, palm's and straight fingers' skin kept out of the phone and the palm touching it.
PHONE_GRIP = np.array([[0.2051, 0.9281, 0.3108, 0.0675], [-0.9289, 0.2847, -0.2368, -0.0382],
                       [-0.3083, -0.2402, 0.9205, 0.0745], [0.0, 0.0, 0.0, 1.0]])
PHONE_REGRIP = 0.046  # the phone slides this far into the hand before the thumb closes it
#: thumb start poses for the collision-aware press solves (flex, abduct, mcp, ip): a grid over
#: the thumb's range; the solve starts from the collision-free ones nearest to the target
_THUMB_STARTS = np.array([(a, b, c, e) for a in np.linspace(-0.5, 1.0, 4) for b in np.linspace(-0.7, 0.9, 5)
                          for c in np.linspace(-0.3, 1.1, 3) for e in np.linspace(-0.35, 1.4, 3)])
#: collision term of the thumb solves: skin (every 2nd vertex) at most ~0.8 mm into the phone
_CLEAR = {"pen_weight": 10.0, "allow": 0.0008, "stride": 2}
DIAL = ("1", "2", "3", "4", "5", "6", "7", "8", "9", "0")
#: the hand adjusts on the phone while dialling: wrist shift (mm, phone frame, applied to the
#: seated grip) per key. From the fixed grip the keys near the thumb's root (6, 9) and key 3 are out
#: of the collision-free reach of the thumb and the far key 1 is at its edge; the shifts (found by a
#: small search: the smallest shift whose collision-aware solve puts the tip within ~0.5 mm of the
#: key and 9 mm above it, with the thumb's skin <= 0.8 mm and the rest of the hand out of the phone)
#: are blended in with minjerk through each key's approach.
_DIAL_SHIFT = {"1": (-2.0, 1.0, -2.0), "2": (3.0, -1.0, 1.0), "3": (3.0, -1.0, 1.0), "4": (5.0, -2.0, 2.0),
               "5": (5.0, -2.0, 2.0), "6": (5.0, -2.0, 2.0), "7": (5.0, -2.0, 2.0), "8": (5.0, -2.0, 2.0),
               "9": (5.0, -2.0, 2.0), "0": (5.0, -2.0, 2.0)}
#: wrist shift (mm) at the knots of the opening push (hinge 0 .. push_max, evenly spaced), for
#: the same reason: the thumb follows the rising display edge
_PUSH_SHIFT = ((0.0, 0.0, 0.0), (3.0, -1.0, 1.0), (1.5, 1.0, -0.5), (0.75, 2.0, -1.25), (0.0, 3.0, -2.0))
#: hinge values the holding fingers are closed against (the display sweeps past the grip)
_SWEEP = [{"hinge": float(h)} for h in np.linspace(0.0, PHONE_OPEN, 16)]


class OpenDialClose(Demo):
    object_id = "phone"
    name = "open-dial-close"
    description = ("hold the closed phone, open it with a thumb push, press 1 2 3 4 5 6 7 8 9 0 "
                   "with the thumb, close it")

    def _build(self):
        r = self.rng
        base = np.zeros(20)
        base[[5, 9, 13, 17]] = [0.10, 0.0, -0.06, -0.16]       # finger spread
        base += r.normal(0, 0.02, 20) * (np.arange(20) % 4 != 1)
        # the index lies along the phone's back edge: it starts slightly extended so that it closes
        # onto the phone instead of starting inside it
        base[4] -= 0.30
        rel_a = PHONE_GRIP.copy()
        rel_b = PHONE_GRIP.copy()
        rel_b[2, 3] -= PHONE_REGRIP
        holders = ("index", "middle", "ring", "little")
        self.base = base
        self._holders = holders
        rel_a = seat_palm(self.hand, self.sdf, rel_a, base, np.eye(4), {"hinge": 0.0})
        rel_b = seat_palm(self.hand, self.sdf, rel_b, base, np.eye(4), {"hinge": PHONE_OPEN})
        self.rel_a, self.ang_a = rel_a, self._close_holders(rel_a)
        self.rel_b, self.ang_b = rel_b, self._close_holders(rel_b)
        self._press_memo = {}
        self._shift_memo = {}
        self._rest_thumb = self._choose_rest_thumb()
        # world placement: keypad end towards the demonstrator, face up tilted towards them
        R = _rot([0, 1, 0], np.pi + r.normal(0, 0.08)) @ _rot([1, 0, 0], np.radians(-20 + r.normal(0, 3)))
        self.P0 = _T((r.normal(-0.03, 0.01), 0.16 + r.normal(0, 0.01), -0.05 + r.normal(0, 0.01)), R)
        self.tremor = Tremor(r)
        self.push_max = 0.42
        tl = self.timeline
        tl.add("hold", self._jit(0.6))
        tl.add("reach_edge", self._jit(0.35))
        tl.add("push_open", self._jit(0.45))
        tl.add("flip_open", self._jit(0.30))
        for k in DIAL:
            tl.add(f"approach_{k}", self._jit(0.22 if k != "1" else 0.40))
            tl.add(f"press_{k}", self._jit(0.12))
            tl.add(f"hold_{k}", self._jit(0.10, 0.4))
            tl.add(f"release_{k}", self._jit(0.12))
        tl.add("thumb_rest", self._jit(0.25))
        tl.add("regrip", self._jit(0.45))
        tl.add("reach_display", self._jit(0.30))
        tl.add("push_close", self._jit(0.45))
        tl.add("withdraw", self._jit(0.25))
        tl.add("fall_closed", self._jit(0.25))
        tl.add("settle", self._jit(0.5))

    def _press(self, wrist, angles, finger, point, normal, lift=0.0, values=None, seed=None, tip_weight=1.0):
        """Collision-aware press: the thumb's tip on ``point + lift * normal`` with its skin out of
        the phone at articulation ``values`` (default: the phone open). Solved in the phone frame
        and memoised there (the grip is rigid, so the world pose and tremor do not change it).
        With ``seed`` (thumb 4-vector(s)) only those starts are refined (poses along a motion)."""
        values = {"hinge": PHONE_OPEN} if values is None else values
        pose = self._pose
        inv = np.linalg.inv(pose)
        rel = inv @ wrist
        target = inv[:3, :3] @ (np.asarray(point) + lift * np.asarray(normal)) + inv[:3, 3]
        nrm = inv[:3, :3] @ np.asarray(normal)
        idx = finger_dofs(finger)
        def q(x):  # rounded, and -0.0 -> 0.0 (tobytes tells them apart)
            return (np.round(np.asarray(x, dtype=np.float64), 7) + 0.0).tobytes()

        key = (finger, q(rel), q(target), q(nrm), q(np.delete(angles, idx)), q(values["hinge"]),
               None if seed is None else q(seed), tip_weight)
        hit = self._press_memo.get(key)
        if hit is None:
            eye = np.eye(4)
            depth = np.inf
            if seed is not None:
                # a pose along a continuous motion: refine the interpolated knot solves
                a, _, depth = solve_finger_clear(self.hand, self.sdf, rel, angles, finger, target, nrm, eye,
                                                 values, starts=list(np.atleast_2d(seed)),
                                                 tip_weight=tip_weight, **_CLEAR)
            if depth > 0.0011:  # no seed, or the refine got caught in the skin: multi-start solve
                skin = FingerSkin(self.hand, rel, finger, 4)
                cand = [skin(x) for x in _THUMB_STARTS]
                pts = np.stack([c[2] for c in cand])
                sd = self.sdf(pts.reshape(-1, 3), eye, values).reshape(len(cand), -1).min(axis=1)
                dist = np.array([np.linalg.norm(c[0] - target) for c in cand])
                order = np.argsort(dist + (sd < 0.001))
                starts = [_THUMB_STARTS[k] for k in order[:3]]
                if seed is not None:
                    starts += list(np.atleast_2d(seed))
                b, _, d2 = solve_finger_clear(self.hand, self.sdf, rel, angles, finger, target, nrm, eye, values,
                                              starts=starts, tip_weight=tip_weight, **_CLEAR)
                if d2 < depth:
                    a = b
            hit = self._press_memo[key] = a[idx]
        out = np.array(angles, dtype=np.float64)
        out[idx] = hit
        return out

    def _close_holders(self, rel, clearance=0.0003):
        """The holding fingers closed onto the phone from ``self.base`` for the wrist ``rel`` (phone
        frame), clear of it over the display's whole sweep; a finger that already touches at the
        base pose is first opened further (the display swings past the index's root)."""
        ang = self.base.copy()
        for f in self._holders:
            for start in (0.0, -0.1, -0.2, -0.3, -0.45, -0.6):
                a, _, dm = close_finger(self.hand, self.sdf, rel, ang, f, np.eye(4), _SWEEP,
                                        clearance=clearance, start=start)
                if dm >= clearance:
                    break
            ang = a
        return ang

    def _shifted(self, shift_mm):
        """The dialling grip with the wrist shifted by ``shift_mm`` (phone frame): (rel, angles) with
        the holding fingers re-closed onto the phone (over the display's sweep). Memoised."""
        key = tuple(float(v) for v in shift_mm)
        hit = self._shift_memo.get(key)
        if hit is None:
            if not any(key):
                hit = (self.rel_a, self.ang_a)
            else:
                rel = _T(np.asarray(key) * 1e-3) @ self.rel_a
                hit = (rel, self._close_holders(rel))
            self._shift_memo[key] = hit
        return hit

    def _grip_blend(self, a, b, u):
        """(rel, angles) between two grips ``a``, ``b`` (each (rel, angles)) at fraction ``u``."""
        if u <= 0.0:
            return a
        if u >= 1.0:
            return b
        return pose_lerp(a[0], b[0], u), _blend(a[1], b[1], u)

    def _push_grip(self, hinge):
        """(rel, angles) of the hand while the thumb pushes the display open to ``hinge``."""
        u = float(np.clip(hinge / self.push_max, 0.0, 1.0)) * (len(_PUSH_SHIFT) - 1)
        j = min(int(np.floor(u)), len(_PUSH_SHIFT) - 2)
        return self._grip_blend(self._shifted(_PUSH_SHIFT[j]), self._shifted(_PUSH_SHIFT[j + 1]), u - j)

    def _push(self, grip, site, hinge, lo, hi, knots=5):
        """Thumb pushing ``site(h) -> (point, normal)`` at hinge ``hinge`` in [lo, hi] with the hand
        at ``grip(h) -> (rel, angles)``: solved at ``knots`` fixed hinge values (full multi-start
        solves, memoised), then refined from the interpolation of the two knots around ``hinge``.
        Returns the frame's (rel, angles)."""
        pose = self._pose
        hs = np.linspace(lo, hi, knots)
        idx = finger_dofs("thumb")
        sols = []
        for hk in hs:
            p, n = site(hk)
            rel, ang = grip(hk)
            sols.append(self._press(pose @ rel, ang, "thumb", p, n, values={"hinge": float(hk)})[idx])
        u = float(np.clip((hinge - lo) / (hi - lo), 0.0, 1.0)) * (knots - 1)
        j = min(int(np.floor(u)), knots - 2)
        seed = _blend(sols[j], sols[j + 1], u - j)
        p, n = site(hinge)
        rel, ang = grip(hinge)
        return rel, self._press(pose @ rel, ang, "thumb", p, n, values={"hinge": float(hinge)}, seed=seed)

    def _flip(self, s, knots=9):
        """Thumb while the display swings open (flip_open at fraction ``s``): from the end of the
        push to above key 1, the wrist moving from the push's last shift to key 1's; solved
        collision-aware against the display at its current hinge, the tip along the straight line
        (phone frame) between the two ends, at ``knots`` fractions and refined per frame from
        their interpolation. Returns (rel, angles, hinge)."""
        pose = self._pose
        idx = finger_dofs("thumb")
        hinge_of = lambda v: self.push_max + (PHONE_OPEN - self.push_max) * minjerk(v)
        g0 = self._shifted(_PUSH_SHIFT[-1])
        g1 = self._shifted(_DIAL_SHIFT[DIAL[0]])
        e, en = self.obj.site_world("display_edge", np.eye(4), {"hinge": self.push_max})
        k1, kn = self.obj.site_world(KEY_NODE[DIAL[0]], np.eye(4))
        k1 = k1 + 0.006 * kn
        a0 = self._press(pose @ g0[0], g0[1], "thumb", pose[:3, :3] @ e + pose[:3, 3], pose[:3, :3] @ en,
                         values={"hinge": self.push_max})
        a1 = self._press(pose @ g1[0], g1[1], "thumb", pose[:3, :3] @ k1 + pose[:3, 3], pose[:3, :3] @ kn)

        def target(v):
            u = minjerk(v)
            p = e + (k1 - e) * u
            n = en + (kn - en) * u
            return pose[:3, :3] @ p + pose[:3, 3], pose[:3, :3] @ (n / np.linalg.norm(n))

        ss = np.linspace(0.0, 1.0, knots)
        sols = [a0[idx]]
        for v in ss[1:-1]:
            g = self._grip_blend(g0, g1, minjerk(v))
            p, n = target(v)
            sols.append(self._press(pose @ g[0], g[1], "thumb", p, n, values={"hinge": float(hinge_of(v))},
                                    seed=_blend(a0[idx], a1[idx], minjerk(v)), tip_weight=0.2)[idx])
        sols.append(a1[idx])
        rel, ang = self._grip_blend(g0, g1, minjerk(s))
        hinge = float(hinge_of(s))
        if s <= 0.0 or s >= 1.0:
            out = np.array(ang, dtype=np.float64)
            out[idx] = sols[0] if s <= 0.0 else sols[-1]
            return rel, out, hinge
        u = s * (knots - 1)
        j = min(int(np.floor(u)), knots - 2)
        seed = np.stack([_blend(sols[j], sols[j + 1], u - j), sols[j], sols[j + 1]])
        p, n = target(s)
        return rel, self._press(pose @ rel, ang, "thumb", p, n, values={"hinge": hinge}, seed=seed,
                                tip_weight=0.2), hinge

    def _thumb_rest(self, wrist, angles):
        a = angles.copy()
        a[finger_dofs("thumb")] = self._rest_thumb
        return a

    def _choose_rest_thumb(self):
        """Thumb angles with the most clearance from the phone over the whole hinge sweep, for
        both grips (the display must be able to swing past the resting thumb)."""
        best, bd = None, -np.inf
        tip = JOINT_INDEX["thumb_tip"]
        for fl in (-0.5, -0.25, 0.0):
            for ab in (-0.3, 0.2, 0.6, 0.9):
                for mcp in (-0.3, 0.2):
                    x = np.array([fl, ab, mcp, 0.1])
                    d = np.inf
                    for rel, ang in ((self.rel_a, self.ang_a), (self.rel_b, self.ang_b)):
                        a = ang.copy()
                        a[finger_dofs("thumb")] = x
                        jw = self.hand.pose(rel, a)
                        v, _ = self.hand.surface(jw)
                        pts = np.vstack([self.hand.segment_vertices(v, sname) for sname in
                                         ("thumb_metacarpal", "thumb_proximal", "thumb_distal")]
                                        + [jw[tip, :3, 3][None]])
                        for h in np.linspace(0, PHONE_OPEN, 7):
                            d = min(d, float(self.sdf(pts, np.eye(4), {"hinge": h}).min()))
                    if d > bd:
                        best, bd = x, d
        return best

    def _key(self, pose, k):
        return self.obj.site_world(KEY_NODE[k], pose)

    def _evaluate(self, i, t, name, s, data):
        obj = self.obj
        pose = self.P0 @ self.tremor(t)
        self._pose = pose
        hinge = 0.0
        contacts = ()
        grip = None  # (rel, angles) of the thumb solves when they differ from the frame's
        if name in ("hold", "reach_edge"):
            rel, ang = self.rel_a, self.ang_a
        elif name == "push_open":
            rel, ang = self._push_grip(self.push_max * minjerk(s))
        elif name == "flip_open":
            rel, ang = self._grip_blend(self._shifted(_PUSH_SHIFT[-1]), self._shifted(_DIAL_SHIFT[DIAL[0]]),
                                        minjerk(s))
        elif name.startswith(("approach", "press", "hold_", "release")):
            k = name.split("_")[1]
            grip = self._shifted(_DIAL_SHIFT[k])
            if name.startswith("approach"):
                j = DIAL.index(k)
                prev = self._shifted(_DIAL_SHIFT[DIAL[j - 1]] if j else _DIAL_SHIFT[k])
                rel, ang = self._grip_blend(prev, grip, minjerk(s))
            else:
                rel, ang = grip
        elif name == "thumb_rest":
            grip = self._shifted(_DIAL_SHIFT[DIAL[-1]])
            rel, ang = self._grip_blend(grip, (self.rel_a, self.ang_a), minjerk(s))
        elif name == "regrip":
            # the phone slides into the hand between the two seated grips; the fingers ease off it
            # on the way (re-seating and re-closing every frame jumped 5 cm where the seat search
            # switched faces)
            u = minjerk(s)
            rel = pose_lerp(self.rel_a, self.rel_b, u)
            ang = _blend(_blend(self.ang_a, self.ang_b, u), self.base, 0.35 * np.sin(np.pi * s) ** 2)
        else:
            rel, ang = self.rel_b, self.ang_b
        wrist = pose @ rel
        rest = self._thumb_rest(wrist, ang)

        def edge(h):
            return obj.site_world("display_edge", pose, {"hinge": h})

        def screen_point(h):
            m = obj.part_world(pose, {"hinge": h})["phone_display"]
            return m[:3, :3] @ np.array([0.0, 0.0, 0.010]) + m[:3, 3], -m[:3, 1]

        if name == "hold":
            ang = rest
        elif name == "reach_edge":
            p, n = edge(0.0)
            closed = {"hinge": 0.0}
            lifted = self._press(wrist, ang, "thumb", p, n, lift=0.010, values=closed)
            if s < 0.6:
                ang = _blend(rest, lifted, minjerk(s / 0.6))
            else:
                ang = _blend(lifted, self._press(wrist, ang, "thumb", p, n, values=closed),
                             minjerk((s - 0.6) / 0.4))
        elif name == "push_open":
            hinge = self.push_max * minjerk(s)
            rel, ang = self._push(self._push_grip, edge, hinge, 0.0, self.push_max)
            contacts = (("thumb", "display_edge", "push"),)
        elif name == "flip_open":
            rel, ang, hinge = self._flip(s)
        elif name.startswith(("approach", "press", "hold_", "release")):
            hinge = PHONE_OPEN
            k = name.split("_")[1]
            p, n = self._key(pose, k)
            gw, ga = pose @ grip[0], grip[1]
            up = _thumb_into(ang, self._press(gw, ga, "thumb", p, n, lift=0.009))
            down = _thumb_into(ang, self._press(gw, ga, "thumb", p, n))
            if name.startswith("approach"):
                prev = _thumb_into(ang, self._previous_thumb(pose, k))
                ang = _blend(prev, up, minjerk(s))
            elif name.startswith("press"):
                ang = _blend(up, down, minjerk(s))
                if s >= 1.0:
                    contacts = (("thumb", KEY_NODE[k], "press"),)
            elif name.startswith("hold_"):
                ang = down
                contacts = (("thumb", KEY_NODE[k], "press"),)
            else:
                ang = _blend(down, up, minjerk(s))
        elif name == "thumb_rest":
            hinge = PHONE_OPEN
            p, n = self._key(pose, DIAL[-1])
            ang = _blend(_thumb_into(ang, self._press(pose @ grip[0], grip[1], "thumb", p, n, lift=0.009)),
                         rest, minjerk(s))
        elif name == "regrip":
            hinge = PHONE_OPEN
            ang = self._thumb_rest(wrist, ang)
        elif name == "reach_display":
            hinge = PHONE_OPEN
            p, n = screen_point(PHONE_OPEN)
            ang = _blend(rest, self._press(wrist, ang, "thumb", p, n), minjerk(s))
        elif name == "push_close":
            hinge = PHONE_OPEN + (2.1 - PHONE_OPEN) * minjerk(s)
            rel, ang = self._push(lambda h: (self.rel_b, self.ang_b), screen_point, hinge, PHONE_OPEN, 2.1)
            contacts = (("thumb", "display_screen", "push"),)
        elif name == "withdraw":
            hinge = 2.1
            p, n = screen_point(hinge)
            ang = _blend(self._press(wrist, ang, "thumb", p, n, values={"hinge": hinge}), rest, minjerk(s))
        elif name == "fall_closed":
            hinge = 2.1 * (1 - minjerk(s))
            ang = rest
        else:
            ang = rest
        values = {"hinge": float(hinge)}
        wrist = pose @ rel
        return FrameState(i, t, wrist, ang, pose, values, self.state_name(values), contacts, name)

    def _previous_thumb(self, pose, k):
        """Thumb pose the approach to key ``k`` starts from (the previous key's, at its grip)."""
        j = DIAL.index(k)
        if j == 0:
            rel, ang = self._shifted(_DIAL_SHIFT[k])
            p, n = self._key(pose, k)
            return self._press(pose @ rel, ang, "thumb", p, n, lift=0.006)
        rel, ang = self._shifted(_DIAL_SHIFT[DIAL[j - 1]])
        p, n = self._key(pose, DIAL[j - 1])
        return self._press(pose @ rel, ang, "thumb", p, n, lift=0.009)


def _blend(a, b, s) -> np.ndarray:
    return np.asarray(a) + (np.asarray(b) - np.asarray(a)) * s


def _thumb_into(angles, src) -> np.ndarray:
    """``angles`` with the thumb's DOFs taken from ``src``."""
    out = np.array(angles, dtype=np.float64)
    idx = finger_dofs("thumb")
    out[idx] = np.asarray(src)[idx]
    return out


# ---------------------------------------------------------------------------------------------
# camera: zoom-out-in
# ---------------------------------------------------------------------------------------------
class ZoomOutIn(Demo):
    object_id = "camera"
    name = "zoom-out-in"
    description = ("the camera stands on the table; the index finger presses the button, the lens "
                   "emerges with a delay, the finger lifts before the lens is out; later the same "
                   "retracts it")
    # from the index finger's side: from the default front view the pressing finger lies behind
    # the back of the hand and the other fingers (13-106 mm of skin in front of its joints in
    # every frame of the press), so its movement is not in the depth data at all
    sensor_view = {"camera_position": (-0.45, 0.40, 0.35)}

    def _build(self):
        r = self.rng
        self.pose = _T((r.normal(0.0, 0.01), 0.0, r.normal(0.0, 0.01)), _rot([0, 1, 0], r.normal(0, 0.06)))
        # hand above the camera, palm down, fingers towards +z (the sensor); placed so that the
        # index tip in a nominal pressing pose sits on the button
        Y = np.array([0.0, 1.0, 0.0])
        Z = np.array([0.0, -0.25, 1.0])
        Z /= np.linalg.norm(Z)
        Y = Y - Y.dot(Z) * Z
        Y /= np.linalg.norm(Y)
        R = np.stack([np.cross(Y, Z), Y, Z], axis=1)
        nominal = np.zeros(20)
        nominal[4:8] = [0.75, 0.0, 0.7, 0.45]
        tip_rel = self.hand.pose(_T(R=R), nominal)[JOINT_INDEX["index_tip"], :3, 3]
        button, _ = self.obj.site_world("button_top", np.eye(4))
        self.rel_hover = _T(button - tip_rel + np.array([0.0, 0.004, 0.0]), R)
        base = np.array([0.35, 0.45, 0.3, 0.3, 0.45, 0.05, 0.5, 0.3, 0.55, 0.0, 0.65, 0.4,
                         0.65, -0.05, 0.7, 0.45, 0.7, -0.12, 0.75, 0.5])
        self.base = base + r.normal(0, 0.03, 20) * (np.arange(20) % 4 != 1)
        self.tremor = Tremor(r, amp_t=0.002, amp_r=0.006)
        tl = self.timeline
        for cycle in ("out", "in"):
            tl.add(f"idle_{cycle}", self._jit(0.7))
            tl.add(f"approach_{cycle}", self._jit(0.35))
            tl.add(f"press_{cycle}", self._jit(0.18))
            tl.add(f"lift_{cycle}", self._jit(0.25))
            tl.add(f"zoom_{cycle}", self._jit(0.9))
        tl.add("idle_end", self._jit(0.6))
        # lens motion: starts after a delay once the button is down, finishes after the lift
        self.delay = self._jit(0.30)

    def _evaluate(self, i, t, name, s, data):
        obj = self.obj
        pose = self.pose
        wrist = pose @ self.rel_hover @ self.tremor(t)
        phase, cycle = name.split("_")
        lens_from, lens_to = (0.0, obj.articulations[0].range[1]) if cycle == "out" else \
            (obj.articulations[0].range[1], 0.0)
        # lens value: depends on time since the press completed
        k = [p[0] for p in self.timeline.phases].index(f"press_{cycle}") if cycle != "end" else None
        lens = 0.0 if cycle in ("out",) else obj.articulations[0].range[1]
        if k is not None:
            _, start, dur, _ = self.timeline.phases[k]
            t_press = start + dur
            zoom_time = 0.75
            u = (t - t_press - self.delay) / zoom_time
            lens = lens_from + (lens_to - lens_from) * float(minjerk(u))
        else:
            lens = 0.0
        button = 0.0
        ang = self.base
        contacts = ()
        bp = lambda b: obj.site_world("button_top", pose, {"button": b, "lens": lens})  # noqa: E731
        if phase == "approach":
            p, n = bp(0.0)
            ang = _blend(self.base, self._press(wrist, self.base, "index", p, n, lift=0.012), minjerk(s))
        elif phase == "press":
            button = obj.articulations[1].range[1] * float(minjerk(s * 1.6))
            p, n = bp(button)
            ang = self._press(wrist, self.base, "index", p, n)
            contacts = (("index", "button_top", "press"),)
        elif phase == "lift":
            button = obj.articulations[1].range[1] * float(1 - minjerk(s * 2.0))
            p, n = bp(0.0)
            ang = _blend(self._press(wrist, self.base, "index", p, n),
                         self._press(wrist, self.base, "index", p, n, lift=0.015), minjerk(s))
        elif phase == "zoom":
            p, n = bp(0.0)
            ang = _blend(self._press(wrist, self.base, "index", p, n, lift=0.015), self.base, minjerk(s))
        values = {"lens": float(lens), "button": float(button)}
        return FrameState(i, t, wrist, ang, pose, values, self.state_name({"lens": lens}), contacts, name)


# ---------------------------------------------------------------------------------------------
# cup: grasp-lift-release
# ---------------------------------------------------------------------------------------------
class GraspLiftRelease(Demo):
    object_id = "cup"
    name = "grasp-lift-release"
    description = "reach, grasp the handle, lift the cup, put it down, release, withdraw"

    def _build(self):
        r = self.rng
        # handle towards the demonstrator's right hand (cup turned 180 degrees about +Y)
        self.P0 = _T((r.normal(-0.01, 0.01), 0.0, r.normal(0.0, 0.01)), _rot([0, 1, 0], np.pi + r.normal(0, 0.1)))
        Y = np.array([1.0, 0.0, 0.0])
        Z = np.array([0.0, 0.0, 1.0])
        R = np.stack([np.cross(Y, Z), Y, Z], axis=1)
        rel = _T((0.0, 0.0, 0.0), R)
        palm_rest = self.hand.rig.rest_world()[JOINT_INDEX["palm"], :3, 3]
        rel[:3, 3] = np.array([0.095, 0.058, 0.062]) - R @ palm_rest
        self.open = np.zeros(20)
        self.open[[1]] = 0.3
        self.open[[5, 9, 13, 17]] = [0.08, 0.0, -0.05, -0.12]
        self.open += r.normal(0, 0.03, 20) * (np.arange(20) % 4 != 1)
        self.rel, self.grip = self._grip(rel, self.open, ("index", "middle", "ring", "little", "thumb"), None)
        self.holding = self._touching(self.rel, self.grip, np.eye(4))
        self.start = self.P0 @ _T((0.06, 0.09, -0.16)) @ self.rel @ _T(R=_rot([0, 0, 1], 0.3))
        self.lift = _T((r.normal(0, 0.01), self._jit(0.12), r.normal(0.02, 0.01)))
        self.tremor = Tremor(r, amp_t=0.002, amp_r=0.005)
        tl = self.timeline
        for name, d in (("rest", 0.4), ("reach", 0.9), ("grasp", 0.35), ("lift", 0.8), ("carry", 0.5),
                        ("lower", 0.8), ("release", 0.35), ("withdraw", 0.8), ("after", 0.3)):
            tl.add(name, self._jit(d))

    def _evaluate(self, i, t, name, s, data):
        grasp_w = self.P0 @ self.rel
        pose = self.P0
        moving = False
        if name == "rest":
            wrist, ang = self.start, self.open
        elif name == "reach":
            wrist, ang = pose_lerp(self.start, grasp_w, minjerk(s)), self.open
        elif name == "grasp":
            wrist, ang = grasp_w, _blend(self.open, self.grip, minjerk(s))
        elif name in ("lift", "carry", "lower"):
            u = {"lift": minjerk(s), "carry": 1.0, "lower": 1.0 - minjerk(s)}[name]
            trem = self.tremor(t) if name == "carry" else np.eye(4)
            pose = _T(self.lift[:3, 3] * u) @ self.P0 @ pose_lerp(np.eye(4), trem, min(u * 3, 1.0))
            wrist, ang = pose @ self.rel, self.grip
            moving = True  # carried: in the hand, off the table
        elif name == "release":
            wrist, ang = grasp_w, _blend(self.grip, self.open, minjerk(s))
        elif name == "withdraw":
            wrist, ang = pose_lerp(grasp_w, self.start, minjerk(s)), self.open
        else:
            wrist, ang = self.start, self.open
        contacts = tuple((f, "cup", "hold") for f in self.holding) \
            if name in ("lift", "carry", "lower") else ()
        return FrameState(i, t, wrist, ang, pose, {}, self.state_name({}, moving), contacts, name)


# ---------------------------------------------------------------------------------------------
# pestle: hold
# ---------------------------------------------------------------------------------------------
class Hold(Demo):
    object_id = "pestle"
    name = "hold"
    description = "hold the pestle in a power grasp, its head resting in the mortar"

    def _build(self):
        r = self.rng
        mortar = self.obj.part("mortar").rest
        tilt = _rot([0, 0, 1], np.radians(18 + r.normal(0, 3))) @ _rot([1, 0, 0], np.radians(r.normal(0, 4)))
        self.P0 = _T(mortar[:3, 3] + np.array([0.0, 0.0215, 0.0]), tilt)
        Y = np.array([1.0, 0.0, 0.0])
        Z = np.array([0.0, 0.0, 1.0])
        R = np.stack([np.cross(Y, Z), Y, Z], axis=1)
        palm_rest = self.hand.rig.rest_world()[JOINT_INDEX["palm"], :3, 3]
        rel = _T(np.array([0.030, 0.105, 0.042]) - R @ palm_rest, R)
        open_ = np.zeros(20)
        open_[[1]] = -0.2
        open_ += r.normal(0, 0.03, 20) * (np.arange(20) % 4 != 1)
        self.rel, self.grip = self._grip(rel, open_, ("index", "middle", "ring", "little", "thumb"), None)
        self.holding = self._touching(self.rel, self.grip, np.eye(4))
        self.tremor = Tremor(r, amp_t=0.0015, amp_r=0.004)
        self.timeline.add("hold", 4.0 / self.fps)

    def _evaluate(self, i, t, name, s, data):
        pose = self.P0
        wrist = pose @ self.rel
        contacts = tuple((f, "pestle", "hold") for f in self.holding)
        return FrameState(i, t, wrist, self.grip, pose, {}, "still", contacts, name)


DEMOS = {d.object_id: {d.name: d} for d in (OpenDialClose, ZoomOutIn, GraspLiftRelease, Hold)}


def get_demo(object_id: str, demo: str, seed: int = 0) -> Demo:
    return DEMOS[object_id][demo](seed=seed)
