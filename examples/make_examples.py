"""Make the example object animations, as an artist would: start from the bundled object asset
(``examples/objects/<id>.glb``) and keyframe the object (a few keys with LINEAR, STEP or
CUBICSPLINE interpolation), never copying a demonstration. Deterministic: the same bytes every run.

    python examples/make_examples.py            # writes examples/{phone_dial,camera_zoom,cup_pour,pestle_crush}.glb

* ``phone_dial.glb``  — the closed phone is picked up from the table (never demonstrated), swung
  open more slowly than in the demonstration, a number is dialled with the thumb (contacts on the
  key nodes in ``extras.hoconv.contacts``), closed and put down again;
* ``camera_zoom.glb`` — the camera on the table zooms out and in twice (the demonstration: once);
* ``cup_pour.glb``    — the cup is lifted, poured (tilted, never demonstrated), set down;
* ``pestle_crush.glb`` — the pestle crushes in the mortar (up/down strokes with a grinding turn,
  CUBICSPLINE keys).
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
FLOAT = 5126
NUMBER = "5551234"


def _q(axis, angle):
    from hoconv import so3
    return so3.from_axis_angle(np.asarray(axis, float), angle)


def _mul(a, b):
    from hoconv import so3
    return so3.multiply(a, b)


def _channel(doc, anim, node, path, times, values, interpolation="LINEAR"):
    times = np.asarray(times, np.float32)
    values = np.asarray(values, np.float32)
    t = doc.add_accessor(times[:, None], FLOAT, "SCALAR", minmax=True)
    v = doc.add_accessor(values.reshape(-1, values.shape[-1]), FLOAT, "VEC4" if path == "rotation" else "VEC3")
    anim["samplers"].append({"input": t, "output": v, "interpolation": interpolation})
    anim["channels"].append({"sampler": len(anim["samplers"]) - 1, "target": {"node": node, "path": path}})


def _base(object_id):
    import hoconv
    asset = hoconv.read(HERE / "objects" / f"{object_id}.glb")
    asset.path = None
    return asset


def _node(asset, name):
    return asset.node_index(name)


def _add_animation(asset, name):
    j = asset.doc.json
    j.setdefault("animations", []).append({"name": name, "channels": [], "samplers": []})
    return j["animations"][-1]


def _rest_t(asset, name):
    return np.array(asset.doc.json["nodes"][_node(asset, name)].get("translation", [0, 0, 0]), float)


def phone(asset):
    from hoconv_plugins.objects.objects import PHONE_OPEN
    an = _add_animation(asset, "phone_dial")
    root = _node(asset, "phone")
    tilt = _mul(_q([0, 1, 0], np.pi), _q([1, 0, 0], np.radians(-20)))
    up = np.array([-0.03, 0.16, -0.05])
    # picked up from the table (0.3-1.1 s), held, put down at the end (7.0-7.8 s)
    _channel(asset.doc, an, root, "translation", [0, 0.3, 1.1, 7.0, 7.8, 8.4],
             [[0.0, 0.0, 0.05], [0.0, 0.0, 0.05], up, up, [0.0, 0.0, 0.05], [0.0, 0.0, 0.05]])
    flat = _q([0, 1, 0], np.pi)
    _channel(asset.doc, an, root, "rotation", [0, 0.3, 1.1, 7.0, 7.8, 8.4], [flat, flat, tilt, tilt, flat, flat])
    disp = _node(asset, "phone_display")
    rest = np.array(asset.doc.json["nodes"][disp].get("rotation", [0, 0, 0, 1]), float)
    hinge = [0.0, 0.0, PHONE_OPEN * 0.35, PHONE_OPEN, PHONE_OPEN, 0.0, 0.0]
    ht = [0, 1.4, 2.0, 2.6, 5.9, 6.8, 8.4]  # opened over 1.2 s (slower than demonstrated)
    _channel(asset.doc, an, disp, "rotation", ht, [_mul(rest, _q([-1, 0, 0], h)) for h in hinge])
    from hoconv_plugins.objects.objects import KEY_NODE
    contacts = [{"time": round(3.0 + 0.38 * i, 3), "finger": "thumb", "target": KEY_NODE[d]}
                for i, d in enumerate(NUMBER)]
    asset.doc.json["nodes"][root]["extras"]["hoconv"]["contacts"] = contacts


def camera(asset):
    from hoconv_plugins.objects.objects import LENS_TRAVEL
    an = _add_animation(asset, "camera_zoom")
    lens = _node(asset, "camera_lens")
    rest = _rest_t(asset, "camera_lens")
    times, values = [0.0], [0.0]
    for start in (1.6, 3.6, 5.6, 7.6):
        out = values[-1] == 0.0
        times += [start, start + 0.7]
        values += [values[-1], LENS_TRAVEL if out else 0.0]
    times.append(9.4)
    values.append(values[-1])
    _channel(asset.doc, an, lens, "translation", times, [rest + np.array([0, 0, v]) for v in values])
    root = _node(asset, "camera")
    q = _q([0, 1, 0], 0.05)
    _channel(asset.doc, an, root, "rotation", [0.0, 9.4], [q, q], "STEP")


def cup(asset):
    an = _add_animation(asset, "cup_pour")
    root = _node(asset, "cup")
    base = np.array([0.0, 0.0, 0.0])
    t = [0.0, 1.8, 2.6, 4.6, 5.4, 7.2]
    up = base + np.array([0.0, 0.14, 0.03])
    _channel(asset.doc, an, root, "translation", t, [base, base, up, up, base, base])
    turn = _q([0, 1, 0], np.pi)
    pour = _mul(_q([0, 0, 1], np.radians(95)), turn)  # tilt away from the handle
    _channel(asset.doc, an, root, "rotation", [0.0, 2.6, 3.3, 3.9, 4.6, 7.2], [turn, turn, pour, pour, turn, turn])


def pestle(asset):
    an = _add_animation(asset, "pestle_crush")
    root = _node(asset, "pestle")
    from hoconv_plugins.objects import get_object
    mortar = get_object("pestle").part("mortar").rest[:3, 3]
    centre = mortar + np.array([0.0, 0.0215, 0.0])
    times = np.round(np.arange(0, 4.01, 0.25), 3)
    pos, rot = [], []
    for k, t in enumerate(times):
        lift = 0.025 if k % 2 else 0.0
        pos.append(centre + np.array([0.006 * np.cos(t * 2.0), lift, 0.006 * np.sin(t * 2.0)]))
        rot.append(_mul(_q([0, 1, 0], 0.4 * t), _q([0, 0, 1], np.radians(18))))
    zero = np.zeros(3)
    cs_pos = np.stack([np.stack([zero, p, zero]) for p in pos])
    cs_rot = np.stack([np.stack([np.zeros(4), q, np.zeros(4)]) for q in rot])
    _channel(asset.doc, an, root, "translation", times, cs_pos, "CUBICSPLINE")
    _channel(asset.doc, an, root, "rotation", times, cs_rot, "CUBICSPLINE")


MAKERS = {"phone_dial": ("phone", phone), "camera_zoom": ("camera", camera), "cup_pour": ("cup", cup),
          "pestle_crush": ("pestle", pestle)}


def make(name, out_dir=HERE) -> Path:
    import hoconv
    object_id, fn = MAKERS[name]
    asset = _base(object_id)
    asset.doc.json["asset"]["generator"] = "hoconv examples/make_examples.py"
    fn(asset)
    out = Path(out_dir) / f"{name}.glb"
    hoconv.write(asset, out)
    return out


def main(argv=None):
    names = (argv or sys.argv[1:]) or list(MAKERS)
    for n in names:
        print(f"wrote {make(n)}")


if __name__ == "__main__":
    main()
