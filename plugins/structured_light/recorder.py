"""Record a scripted demonstration through the sensor into a capture directory (DESIGN.md section 8).

Layout written (into a temporary sibling directory, renamed into place at the end)::

    capture.json       format, fps, frames, timestamps, sensor model + every SensorParams field,
                       camera_pose (world-from-camera 4x4, OpenCV axes), depth_scale (1000 = mm),
                       object id, demo, seed, noise preset, simulator name + version, the
                       demonstrator's tracking hand model (skeleton, DOFs, segment radii)
    intrinsic.json     Open3D PinholeCameraIntrinsic JSON: width, height, intrinsic_matrix
                       (column-major, as open3d writes it)
    color/000000.png   8-bit RGB, registered to depth
    depth/000000.png   16-bit depth in mm, 0 = no measurement
    labels.json        sparse "manual" labels: hand joint positions (camera frame, m, with a
                       labeller's 2 mm error) and pixels in frame 0 and in up to 4 key frames where
                       the hand is most occluded
    groundtruth/frames.npz   per frame: times (T,), wrist (T,4,4), hand_angles (T,20),
                       hand_rotations (T,26,4) local xyzw, joints_world (T,26,3), object_pose (T,4,4),
                       articulations (T,A), state (T,) index into meta.states, hand_visible (T,)
                       fraction of hand joints seen (their pixel shows the hand within 2 cm of the
                       joint's depth), contact (T,5) bool per finger
    groundtruth/meta.json    names: joints, dofs, articulations, states; contacts per frame
                       (finger, target, kind); phases per frame

Images stream to disk as they are rendered; ground truth is ~1.6 kB per frame (kept in memory).
PNG files carry no timestamps: the same seed writes the same bytes.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections import deque
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from PIL import Image

from hoconv import __version__
from hoconv.errors import UsageError
from hoconv.hand import FINGERS, JOINTS, JOINT_INDEX
from hoconv.package import npz_bytes
from hoconv.progress import Progress

from . import demos as demos_mod
from .demonstrator import SKIN_ALBEDO, demonstrator
from .sensor import (LABEL_BACKGROUND, LABEL_HAND, LABEL_OBJECT, LABEL_PROP, SceneMesh, SensorParams,
                     StructuredLightSensor, sensor_params)
import trimesh

SIMULATOR = "hoconv structured_light"


def room_meshes() -> list[SceneMesh]:
    """Static room: table slab (top at y = 0), back wall, floor."""
    out = []
    for name, ext, c, alb in (("table", (1.6, 0.04, 1.25), (0.0, -0.02, -0.35), (0.22, 0.27, 0.24)),
                              ("wall", (3.0, 2.5, 0.04), (0.0, 0.45, -1.0), (0.50, 0.50, 0.53)),
                              ("floor", (3.0, 0.04, 3.0), (0.0, -0.78, 0.0), (0.30, 0.28, 0.26))):
        m = trimesh.creation.box(extents=ext)
        m.apply_translation(c)
        out.append(SceneMesh(name, np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.uint32),
                             alb, LABEL_BACKGROUND, dynamic=False))
    return out


class SceneBuilder:
    """Posed triangle meshes of one frame: room + object parts + demonstrator hand + arm."""

    def __init__(self, demo):
        self.demo = demo
        self.hand = demo.hand
        self.room = room_meshes()
        self.parts = [(p, np.asarray(p.mesh.vertices), np.asarray(p.mesh.faces, np.uint32))
                      for p in demo.obj.parts if p.mesh is not None]
        self.arm_faces = np.asarray(self.hand.extra_faces, np.uint32)
        nsk = int((self.hand.extra_albedo == np.asarray(SKIN_ALBEDO)).all(axis=1).sum())
        self.n_arm_faces = nsk
        self._props: dict = {}

    def meshes(self, f) -> tuple[list[SceneMesh], np.ndarray]:
        jw = self.hand.pose(f.wrist, f.angles)
        hv, ev = self.hand.surface(jw)
        out = list(self.room)
        world = self.demo.obj.part_world(f.object_pose, f.articulations)
        for p, v, fc in self.parts:
            m = world[p.name]
            if p.role == "prop":  # a passive prop does not move: the same mesh object every frame,
                hit = self._props.get(p.name)  # so the sensor's static-scene cache holds
                if hit is None or not np.array_equal(hit[0], m):
                    hit = self._props[p.name] = (m.copy(), SceneMesh(p.name, v @ m[:3, :3].T + m[:3, 3], fc,
                                                                     p.albedo, LABEL_PROP, dynamic=False))
                out.append(hit[1])
                continue
            out.append(SceneMesh(p.name, v @ m[:3, :3].T + m[:3, 3], fc, p.albedo, LABEL_OBJECT, dynamic=True))
        out.append(SceneMesh("hand", hv, self.hand.faces, SKIN_ALBEDO, LABEL_HAND))
        k = self.n_arm_faces
        out.append(SceneMesh("forearm", ev, self.arm_faces[:k], SKIN_ALBEDO, LABEL_HAND))
        out.append(SceneMesh("sleeve", ev, self.arm_faces[k:], tuple(self.hand.extra_albedo[-1]), LABEL_BACKGROUND))
        return out, jw


def _png(path: Path, array: np.ndarray):
    mode = "I;16" if array.dtype == np.uint16 else "RGB"
    img = Image.fromarray(array, mode=mode) if mode == "RGB" else Image.frombuffer(
        "I;16", (array.shape[1], array.shape[0]), np.ascontiguousarray(array, dtype="<u2").tobytes(), "raw", "I;16", 0, 1)
    img.save(path, format="PNG", compress_level=1)


def check_output_dir(out: Path, force: bool):
    if out.exists() and not out.is_dir():
        raise UsageError("output exists and is not a directory", out)
    if out.is_dir() and any(out.iterdir()) and not force:
        raise UsageError("output directory is not empty (use --force to replace it)", out)
    parent = out.parent if str(out.parent) else Path(".")
    if not parent.is_dir():
        raise UsageError("output's parent folder does not exist", out)


def record(object_id: str, demo: str, out_dir, *, seed: int = 0, noise: str = "default", frames: int | None = None,
           force: bool = False, sensor: dict | None = None, write_images: bool = True, progress: bool | None = None) -> dict:
    """Simulate ``demo`` on ``object_id`` and write the capture to ``out_dir``. Returns a summary."""
    out = Path(out_dir)
    if object_id not in demos_mod.DEMOS:
        raise UsageError(f"unknown object {object_id!r} (choose: {', '.join(sorted(demos_mod.DEMOS))})")
    if demo not in demos_mod.DEMOS[object_id]:
        raise UsageError(f"unknown demo {demo!r} for {object_id} (choose: {', '.join(demos_mod.DEMOS[object_id])})")
    if frames is not None and frames < 1:
        raise UsageError("--frames must be at least 1")
    d = demos_mod.get_demo(object_id, demo, seed)
    params = sensor_params(noise, **{**d.sensor_view, **(sensor or {})})
    check_output_dir(out, force)
    n = d.n_frames if frames is None else min(int(frames), d.n_frames) if object_id != "pestle" else int(frames)
    parent = out.parent if str(out.parent) else Path(".")
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", dir=parent))
    try:
        summary = _record_into(tmp, d, params, n, seed, noise, write_images, progress)
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return summary


def _record_into(tmp: Path, d, params: SensorParams, n: int, seed: int, noise: str, write_images: bool, progress):
    sensor = StructuredLightSensor(params)
    builder = SceneBuilder(d)
    (tmp / "color").mkdir()
    (tmp / "depth").mkdir()
    (tmp / "groundtruth").mkdir()
    T = n
    art_names = [a.name for a in d.obj.articulations]
    gt = {"times": np.zeros(T), "wrist": np.zeros((T, 4, 4)), "hand_angles": np.zeros((T, 20)),
          "hand_rotations": np.zeros((T, 26, 4)), "joints_world": np.zeros((T, 26, 3)),
          "object_pose": np.zeros((T, 4, 4)), "articulations": np.zeros((T, len(art_names))),
          "state": np.zeros(T, dtype=np.int32), "hand_visible": np.zeros(T), "contact": np.zeros((T, 5), bool)}
    contacts, phases = [], []
    # PNG encoding (zlib, outside the GIL) overlaps the next frame's rendering in one writer
    # thread; at most a few frames wait, so memory stays flat with the frame count
    writer = ThreadPoolExecutor(max_workers=1)
    pending: deque = deque()

    def _write(path, array):
        pending.append(writer.submit(_png, path, array))
        while len(pending) > 4:
            pending.popleft().result()

    with writer, Progress(T, f"simulate {d.object_id} {d.name}", enabled=progress) as bar:
        for i in range(T):
            f = d.frame(i) if i < d.n_frames else _repeat(d.frame(d.n_frames - 1), i, d.fps)
            meshes, jw = builder.meshes(f)
            rng = np.random.default_rng([seed, 1, i])
            fr = sensor.render(meshes, rng)
            if write_images:
                _write(tmp / "color" / f"{i:06d}.png", fr.color)
                _write(tmp / "depth" / f"{i:06d}.png", fr.depth_mm)
            joints = jw[:, :3, 3]
            uvz = sensor.project(joints)
            u = np.clip(np.rint(uvz[:, 0]).astype(int), 0, params.width - 1)
            v = np.clip(np.rint(uvz[:, 1]).astype(int), 0, params.height - 1)
            gt["times"][i] = f.time
            gt["wrist"][i] = f.wrist
            gt["hand_angles"][i] = f.angles
            gt["hand_rotations"][i] = d.hand.rig.local_rotations(f.angles[None])[0]
            gt["joints_world"][i] = joints
            gt["object_pose"][i] = f.object_pose
            gt["articulations"][i] = [f.articulations.get(a, 0.0) for a in art_names]
            gt["state"][i] = list(d.obj.states).index(f.state)
            # a joint is seen when its pixel shows the hand at (about) the joint's own depth: not
            # hidden behind the object or behind another part of the hand, and not a hole
            seen = (fr.label[v, u] == LABEL_HAND) & (np.abs(fr.depth_mm[v, u] / 1000.0 - uvz[:, 2]) < 0.02)
            gt["hand_visible"][i] = float(np.mean(seen))
            for c in f.contacts:
                gt["contact"][i, FINGERS.index(c[0])] = True
            contacts.append([list(c) for c in f.contacts])
            phases.append(f.phase)
            bar.update()
        while pending:
            pending.popleft().result()
    # deterministic bytes (np.savez stamps the zip members with the current time)
    (tmp / "groundtruth" / "frames.npz").write_bytes(npz_bytes(gt))
    meta = {"joints": list(JOINTS), "dofs": [d_.name for d_ in d.hand.rig.dofs], "articulations": art_names,
            "states": list(d.obj.states), "fingers": list(FINGERS), "contacts": contacts, "phases": phases,
            "frames": T, "object": d.obj.description()}
    (tmp / "groundtruth" / "meta.json").write_text(json.dumps(meta, indent=1) + "\n")
    times = [round(i / params.fps, 6) for i in range(T)]
    cap = {"format": "hoconv-capture", "version": 1, "fps": params.fps, "frames": T, "timestamps": times,
           "object": d.obj.id, "demo": d.name, "demo_description": d.description, "seed": seed, "noise": noise,
           "sensor": {"model": "structured-light projector-camera pair (Kinect v1 like)",
                      "params": params.as_dict()},
           "camera_pose": np.round(sensor.pose, 9).tolist(), "depth_scale": 1000.0,
           "color_registered_to_depth": True,
           "simulator": {"name": SIMULATOR, "version": __version__},
           "hand_model": d.hand.description()}
    (tmp / "capture.json").write_text(json.dumps(cap, indent=1) + "\n")
    K = params.intrinsic_matrix
    (tmp / "intrinsic.json").write_text(json.dumps(
        {"width": params.width, "height": params.height,
         "intrinsic_matrix": [float(x) for x in K.T.reshape(-1)]}, indent=1) + "\n")
    (tmp / "labels.json").write_text(json.dumps(_labels(gt, sensor, seed), indent=1) + "\n")
    return {"object": d.obj.id, "demo": d.name, "frames": T, "seed": seed, "noise": noise,
            "duration": T / params.fps}


def _repeat(f, i, fps):
    return demos_mod.FrameState(i, i / fps, f.wrist, f.angles, f.object_pose, f.articulations, f.state,
                                f.contacts, f.phase)


def _labels(gt, sensor: StructuredLightSensor, seed: int, n_key: int = 4) -> dict:
    T = len(gt["times"])
    # frame 0, plus up to n_key frames where the hand is least visible (a labeller marks the
    # frames the tracker is most likely to lose): occluded at all, at least 15 frames apart
    order = [0]
    vis = gt["hand_visible"]
    for i in np.argsort(vis, kind="stable"):
        if len(order) > n_key:
            break
        if vis[i] < min(0.75, float(np.median(vis))) and all(abs(int(i) - j) >= 15 for j in order):
            order.append(int(i))
    rng = np.random.default_rng([seed, 2])
    inv = np.linalg.inv(sensor.pose)
    frames = []
    for i in sorted(order):
        jw = gt["joints_world"][i] + rng.normal(0, 0.002, (26, 3))
        cam = jw @ inv[:3, :3].T + inv[:3, 3]
        px = sensor.project(jw)[:, :2]
        frames.append({"frame": int(i), "reason": "first frame" if i == 0 else "hand badly occluded",
                       "hand_visible": round(float(vis[i]), 3),
                       "joints_camera": np.round(cam, 5).tolist(), "joints_pixel": np.round(px, 2).tolist()})
    return {"format": "hoconv-labels", "version": 1, "side": "right", "joints": list(JOINTS),
            "frame": "camera (OpenCV axes: x right, y down, z forward), metres; pixels (u, v)",
            "labeller_error_m": 0.002, "frames": frames}
