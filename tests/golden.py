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
