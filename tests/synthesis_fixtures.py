"""Shared inputs of the synthesis tests.

``PACKAGE`` is an ORACLE package of the first 75 frames of the phone demonstration (hold, open,
press "1"); regenerate it with::

    python -c "from hoconv_plugins.structured_light.recorder import record; \\
      record('phone', 'open-dial-close', '/tmp/t_phone', frames=75, write_images=False, force=True)"
    python -c "from hoconv_plugins.synthesis.oracle import oracle_package; from hoconv import package; \\
      package.save(oracle_package('/tmp/t_phone'), 'tests/data/synthesis/phone_oracle.hopkg')"

:func:`tiny_phone` keyframes the bundled phone (2 s: opened 0.3-1.1 s, thumb on key 5 at 1.6 s).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PACKAGE = Path(__file__).resolve().parent / "data" / "synthesis" / "phone_oracle.hopkg"
FLOAT = 5126


def tiny_phone(path, *, interpolation="LINEAR", contacts=None, hinge_node="phone_display", nan=False,
               animate=True, duration=2.0) -> Path:
    import hoconv
    from hoconv import so3

    asset = hoconv.read(ROOT / "examples" / "objects" / "phone.glb")
    doc = asset.doc
    j = doc.json
    names = [n.get("name") for n in j["nodes"]]
    root = names.index("phone")
    j["nodes"][root]["extras"]["hoconv"]["contacts"] = (
        [{"time": 1.6, "finger": "thumb", "target": "key_5"}] if contacts is None else contacts)
    if hinge_node != "phone_display":
        j["nodes"][names.index("phone_display")]["name"] = hinge_node
    if animate:
        disp = names.index("phone_display")
        t = np.array([0.0, 0.3, 1.1, duration], np.float32)
        h = np.array([0.0, 0.0, 2.72, 2.72])
        q = so3.from_axis_angle([-1.0, 0, 0], h).astype(np.float32)
        if nan:
            q[2, 0] = np.nan
        tin = doc.add_accessor(t[:, None], FLOAT, "SCALAR", minmax=True)
        if interpolation == "CUBICSPLINE":
            vals = np.zeros((4, 3, 4), np.float32)
            vals[:, 1] = q
            out = doc.add_accessor(vals.reshape(-1, 4), FLOAT, "VEC4")
        else:
            out = doc.add_accessor(q, FLOAT, "VEC4")
        j["animations"] = [{"name": "open", "samplers": [{"input": tin, "output": out, "interpolation": interpolation}],
                            "channels": [{"sampler": 0, "target": {"node": disp, "path": "rotation"}}]}]
    from hoconv_plugins.gltf.document import write_glb
    write_glb(doc, Path(path))
    return Path(path)
