"""The synthesis pipeline: an explicit ordered list of named passes (DESIGN.md section 4).

Passes come from ``hoconv_register_passes`` (every plugin's factories; a factory named like an
earlier one replaces it). The default order is ``keyposes, retarget, interpolate, blend``;
``passes=[...]`` chooses the list and its order (a third-party pass is run where it is named, or
after ``blend`` if it is registered with ``after = "<pass>"`` / at the end with ``auto = True``).
A factory is called with the run's options (each takes the ones it knows) and returns a pass
``fn(state) -> state`` (:class:`hoconv_plugins.synthesis.state.SynthState`).
"""
from __future__ import annotations

import time

import numpy as np

from hoconv import so3
from hoconv.errors import HoconvError, InputError, UsageError
from hoconv.hand import HandMotion

from . import geometry as geo
from .keyposes import medoid_pose
from .state import SynthState
from .track import object_track

DEFAULT_PASSES = ("keyposes", "retarget", "interpolate", "blend")


def registered_passes(pm=None) -> dict:
    from hoconv.plugin import get_plugin_manager

    pm = pm or get_plugin_manager()
    out = {}
    for group in pm.hook.hoconv_register_passes():
        for f in group or []:
            name = getattr(f, "name", None)
            if not name:
                raise UsageError(f"a plugin registered a pass factory without a name: {f!r}")
            out[name] = f
    return out


def pass_order(passes=None, registry=None) -> list[str]:
    registry = registry if registry is not None else registered_passes()
    if passes is None:
        order = [p for p in DEFAULT_PASSES if p in registry]
        for name, f in registry.items():
            if name in order:
                continue
            after = getattr(f, "after", None)
            if after in order:
                order.insert(order.index(after) + 1, name)
            elif getattr(f, "auto", False):
                order.append(name)
        return order
    if isinstance(passes, str):
        passes = [p.strip() for p in passes.split(",") if p.strip()]
    unknown = [p for p in passes if p not in registry]
    if unknown:
        raise UsageError(f"unknown pass {unknown[0]!r} (have: {', '.join(sorted(registry))})")
    return list(passes)


def _reference_rotation(package) -> np.ndarray:
    for st in package.states:
        w = package.arrays.get(f"prior/{st['name']}/wrist")
        if w is not None and len(w):
            return np.asarray(w[0][:3, :3], dtype=np.float64)
    return np.eye(3)


def synthesize(asset, package, rig, *, passes=None, contacts=None, object_name=None, fps: float = 30.0,
               timings: dict | None = None, stage=None, **options) -> tuple[HandMotion, SynthState]:
    """Run the passes; returns the world-space HandMotion for ``rig`` and the final state.
    ``stage(name)``, if given, is called as each step starts (``track``, then every pass)."""
    timings = {} if timings is None else timings
    stage = stage or (lambda name: None)
    stage("track")
    t = time.perf_counter()
    track = object_track(asset, package, object_name=object_name, contacts=contacts, fps=fps)
    sdf = geo.ObjectSDF(track.parts) if track.parts else None
    timings["track"] = time.perf_counter() - t
    demo = geo.demonstrator_rig(package)
    registry = registered_passes()
    order = pass_order(passes, registry)
    state = SynthState(track=track, package=package, rig=rig, demonstrator=demo, hand=demo,
                       ref=_reference_rotation(package), options={**options, "_sdf": sdf, "_path": asset.path})
    for name in order:
        stage(name)
        t = time.perf_counter()
        fn = registry[name](**options)
        state = fn(state)
        if not isinstance(state, SynthState):
            raise InputError(f"pass {name!r} returned {type(state).__name__}, not a synthesis state")
        timings[name] = time.perf_counter() - t
        state.log.setdefault("passes", []).append(name)
    t = time.perf_counter()
    motion, state = finish(state)
    timings["compose"] = time.perf_counter() - t
    return motion, state


def finish(state: SynthState) -> tuple[HandMotion, SynthState]:
    """Fill what the passes left (no keys: the typical pose of the state; NaN gaps: linear),
    retarget if no pass did, and compose the world motion (wrist = object pose @ wrist_obj)."""
    from dataclasses import replace

    T = len(state.times)
    poses = state.poses
    if poses is None:
        if state.keys:
            kt = np.array([k.time for k in state.keys])
            kp = np.stack([k.pose for k in state.keys])
            poses = np.stack([np.interp(state.times, kt, kp[:, d]) for d in range(26)], 1)
        else:
            poses = np.repeat(medoid_pose(state.package, state.track.state_at(0), state.ref)[None], T, 0)
    poses = np.array(poses)
    bad = ~np.all(np.isfinite(poses), axis=1)
    if bad.all():
        poses[:] = medoid_pose(state.package, state.track.state_at(0), state.ref)
    elif bad.any():
        good = np.flatnonzero(~bad)
        for d in range(26):
            poses[bad, d] = np.interp(np.flatnonzero(bad), good, poses[good, d])
    if state.space != "rig":
        from .retarget import DEFAULTS, retarget_poses
        poses = retarget_poses(poses, state.hand, state.rig, state.ref, DEFAULTS["gn_iterations"])
        state = replace(state, hand=state.rig, space="rig")
    rig = state.rig
    poses[:, 6:] = rig.clamp(poses[:, 6:])
    wrist_obj = geo.wrist_matrix(poses, state.ref)
    wrist = state.track.pose @ wrist_obj
    # rigid part only (an animated object may carry scale)
    t, q, _s = so3.decompose(wrist)
    wrist = so3.compose(t, q)
    rot = rig.local_rotations(poses[:, 6:])
    motion = HandMotion(state.times - 0.0, wrist, rot)
    return motion, replace(state, poses=poses)


def check_finite(motion: HandMotion):
    if not (np.all(np.isfinite(motion.wrist)) and np.all(np.isfinite(motion.rotations))):
        raise HoconvError("synthesis produced non-finite hand poses (internal problem)")
