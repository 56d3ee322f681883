"""Golden-file comparison: whole outputs compared byte for byte with files in tests/golden/.

Regenerate after an intended change with ``make golden`` (``HOCONV_UPDATE_GOLDEN=1``).
"""
from __future__ import annotations

import hashlib
import os
import shutil
from pathlib import Path

GOLDEN = Path(__file__).parent / "golden"


def assert_golden(produced: Path, name: str) -> None:
    """Fail unless ``produced`` has exactly the bytes of ``tests/golden/<name>``."""
    produced = Path(produced)
    golden = GOLDEN / name
    if os.environ.get("HOCONV_UPDATE_GOLDEN") == "1":
        golden.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(produced, golden)
        return
    assert golden.exists(), f"no golden file {golden}; create it with 'make golden'"
    a, b = produced.read_bytes(), golden.read_bytes()
    if a != b:
        raise AssertionError(
            f"{produced} differs from golden {golden} ({len(a)} vs {len(b)} bytes, sha256 "
            f"{hashlib.sha256(a).hexdigest()[:12]} vs {hashlib.sha256(b).hexdigest()[:12]}); if the "
            f"change is intended, run 'make golden' and review the diff")


def assert_rebuilt(produced: Path, committed: Path, *, atol: float = 1e-7, rel: float = 1e-12) -> None:
    """A committed build artifact (a GLB or JSON under rigs/ or examples/) and its rebuild are the
    same: byte for byte, or else, for the last bits that follow the numpy / LAPACK build, a GLB
    with the same JSON (numbers to ``rel``) and every float accessor within ``atol`` (integers
    exact), a JSON with the same values (floats to ``rel``). Anything more fails."""
    import json

    import numpy as np

    a, b = Path(produced).read_bytes(), Path(committed).read_bytes()
    if a == b:
        return
    name = Path(committed).name
    if name.endswith(".json"):
        assert values_close(json.loads(a), json.loads(b), rel), f"{name}: the rebuilt JSON differs"
        return
    import pygltflib
    ga, gb = pygltflib.GLTF2.load_from_bytes(a), pygltflib.GLTF2.load_from_bytes(b)
    assert values_close(json.loads(ga.to_json()), json.loads(gb.to_json()), rel), f"{name}: the rebuilt glTF JSON differs"
    blob_a, blob_b = ga.binary_blob(), gb.binary_blob()
    assert len(blob_a) == len(blob_b), f"{name}: the rebuilt binary chunk has another size"
    size = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
    dtype = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
    covered = np.zeros(len(blob_a), bool)
    for i, acc in enumerate(ga.accessors):
        if acc.bufferView is None:
            continue
        bv = ga.bufferViews[acc.bufferView]
        dt = np.dtype(dtype[acc.componentType])
        n = acc.count * size[acc.type]
        off = (bv.byteOffset or 0) + (acc.byteOffset or 0)
        x = np.frombuffer(blob_a, dt, n, off)
        y = np.frombuffer(blob_b, dt, n, off)
        covered[off:off + n * dt.itemsize] = True
        if dt == np.float32:
            assert np.allclose(x, y, rtol=0, atol=atol), f"{name}: accessor {i} differs by {np.abs(x - y).max()}"
        else:
            assert np.array_equal(x, y), f"{name}: accessor {i} (integers) differs"
    rest = ~covered
    assert np.array_equal(np.frombuffer(blob_a, np.uint8)[rest], np.frombuffer(blob_b, np.uint8)[rest]), \
        f"{name}: bytes outside the accessors differ"


def values_close(x, y, rel: float) -> bool:
    """JSON values equal, floats to ``rel``."""
    if isinstance(x, dict):
        return isinstance(y, dict) and set(x) == set(y) and all(values_close(x[k], y[k], rel) for k in x)
    if isinstance(x, list):
        return isinstance(y, list) and len(x) == len(y) and all(values_close(u, v, rel) for u, v in zip(x, y))
    if isinstance(x, float) or isinstance(y, float):
        return isinstance(x, (int, float)) and isinstance(y, (int, float)) and \
            abs(x - y) <= rel * max(abs(x), abs(y), 1e-12)
    return x == y
