"""Independent glTF consumers for the tests: the Khronos glTF validator and three.js GLTFLoader,
both run with Node (scripts in tests/js/, packages in tests/js/node_modules from
``npm ci --prefix tests/js``).

    from clients import validate, three_load
    report = validate("out.glb")        # {"numErrors": 0, "numWarnings": ..., "messages": [...]}
    scene = three_load("out.glb")       # {"ok": True, "skinnedMeshes": [...], "animations": [...]}

Tests that need them take the ``node_clients`` fixture (or carry ``@pytest.mark.node``): they are
skipped only when ``node`` is not on PATH, and even then they fail when the ``CI`` environment
variable is set. node being present without tests/js/node_modules is an error, never a skip.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
from pathlib import Path

JS_DIR = Path(__file__).resolve().parent / "js"
NODE_MODULES = JS_DIR / "node_modules"
REQUIRED_PACKAGES = ("gltf-validator", "three")
TIMEOUT = float(os.environ.get("HOCONV_NODE_TIMEOUT", "300"))


class ClientError(RuntimeError):
    """A node client could not run or printed something that is not its JSON report."""


def node_executable() -> str | None:
    return shutil.which("node")


def in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


def missing_packages() -> list[str]:
    return [p for p in REQUIRED_PACKAGES if not (NODE_MODULES / p / "package.json").is_file()]


def problem() -> str | None:
    """Why the clients cannot run (None: they can)."""
    if node_executable() is None:
        return "node is not on PATH"
    missing = missing_packages()
    if missing:
        return (f"node packages missing from {NODE_MODULES} ({', '.join(missing)}); "
                f"run 'npm ci --prefix tests/js' (or 'make setup')")
    return None


def _run(script: str, paths) -> list[dict]:
    paths = list(paths)
    if not paths:
        return []
    why = problem()
    if why:
        raise ClientError(why)
    paths = [os.path.abspath(os.fspath(p)) for p in paths]  # node runs in tests/js
    try:
        proc = subprocess.run([node_executable(), str(JS_DIR / script), *paths], cwd=JS_DIR,
                              capture_output=True, text=True, timeout=TIMEOUT)
    except subprocess.TimeoutExpired as e:
        raise ClientError(f"{script} timed out after {TIMEOUT:.0f} s on {paths}") from e
    # exit 0: all fine, 1: some file has errors (still a full report); anything else: it broke
    if proc.returncode not in (0, 1):
        raise ClientError(f"{script} exited {proc.returncode}: {proc.stderr.strip()[-2000:]}")
    try:
        report = json.loads(proc.stdout)
    except json.JSONDecodeError as e:
        raise ClientError(f"{script} printed no JSON report (exit {proc.returncode}): "
                          f"{proc.stdout[:500]!r} {proc.stderr.strip()[-2000:]}") from e
    files = report["files"]
    if len(files) != len(paths):
        raise ClientError(f"{script} reported {len(files)} files for {len(paths)} inputs")
    if "three" in report:
        for f in files:
            f["three"] = report["three"]
    return files


def validate_many(paths) -> list[dict]:
    """Khronos validator reports for several files in one node process."""
    return _run("validate.mjs", paths)


def validate(path) -> dict:
    """The Khronos validator's report on one file: numErrors, numWarnings, numInfos, numHints,
    messages [{code, message, pointer, offset, severity (0 error, 1 warning, 2 info, 3 hint),
    severityName}], info, and 'error' if it could not read the file (or an external resource)."""
    return validate_many([path])[0]


def three_load_many(paths) -> list[dict]:
    return _run("three_load.mjs", paths)


def three_load(path) -> dict:
    """What three.js GLTFLoader makes of one file: ok, errors, warnings, scenes, sceneNodes,
    nodes, meshes, skinnedMeshes [{name, bones, boneNames, vertexCount}],
    animations [{name, duration, tracks, trackNames}]."""
    return three_load_many([path])[0]


def three_signature(report: dict) -> dict:
    """A three_load report without the file name, for comparing two files' loads."""
    return {k: v for k, v in report.items() if k not in ("file",)}


ERROR, WARNING, INFO, HINT = 0, 1, 2, 3  # the validator's message severities


def error_codes(report: dict, max_severity: int = ERROR) -> list[str]:
    """Codes of the messages at least as severe as ``max_severity`` (default: errors only)."""
    return [m["code"] for m in report.get("messages", []) if m.get("severity") <= max_severity]


def describe_errors(report: dict, max_severity: int = WARNING) -> str:
    """A readable summary of a validator report for assert messages: counts, then one line per
    message at least as severe as ``max_severity`` (default: errors and warnings)."""
    names = {ERROR: "error", WARNING: "warning", INFO: "info", HINT: "hint"}
    lines = [f"{report.get('file')}: {report.get('numErrors')} errors, {report.get('numWarnings')} warnings, "
             f"{report.get('numInfos')} infos"]
    if report.get("error"):
        lines.append(f"  could not validate: {report['error']}")
    lines += [f"  {names.get(m.get('severity'), m.get('severity'))} {m['code']} at {m.get('pointer')}: {m['message']}"
              for m in report.get("messages", []) if m.get("severity", 99) <= max_severity]
    return "\n".join(lines)
