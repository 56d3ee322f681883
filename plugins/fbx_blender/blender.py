"""Finding (or installing) a Blender to run, and running scripts in it.

Blender is used as a subprocess because bpy pins its own numpy. Where it comes from, in order:

1. ``HOCONV_BLENDER``: a ``blender`` executable, a Python interpreter that can ``import bpy``
   (its file name starts with ``python``), or a virtual environment directory holding one.
2. A virtual environment hoconv creates on first use (``HOCONV_BLENDER_VENV``, default
   ``$XDG_CACHE_HOME/hoconv/blender-venv``, i.e. ``~/.cache/hoconv/blender-venv``) with
   ``pip install bpy`` (Blender as a Python module, ~370 MB). Creation is guarded by a lock file,
   idempotent, and marked complete only after ``import bpy`` worked in it. Set
   ``HOCONV_BLENDER_INSTALL=0`` to forbid the install (then a missing Blender is an error).

Scripts (``bscripts/*.py``) get one JSON argument after ``--`` and write a JSON result file; any
failure is raised as a one-line :class:`hoconv.errors.InputError`. ``HOCONV_BLENDER_TIMEOUT``
(seconds, default 300) bounds each run; a run that takes longer is killed.
"""
from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

try:
    import fcntl
except ImportError:  # Windows: no advisory locks; concurrent first installs are not guarded
    fcntl = None

from hoconv.errors import InputError, UsageError

BSCRIPTS = Path(__file__).resolve().parent / "bscripts"
#: what the venv installs (override: HOCONV_BPY_REQUIREMENT); bpy wheels exist for one Python
#: minor version each: 5.0 needs 3.11
BPY_REQUIREMENT = "bpy>=5.0,<6"
BPY_PYTHON = (3, 11)
DEFAULT_TIMEOUT = 300.0
INSTALL_HINT = ("FBX needs Blender: let hoconv install it (pip install bpy into a private venv; needs "
                "Python 3.11 and network access), or set HOCONV_BLENDER=/path/to/blender")
MARKER = ".hoconv-bpy-ok"


class BlenderError(InputError):
    """Blender is missing, failed, crashed or timed out."""


@dataclass(frozen=True)
class Blender:
    """A way to run scripts with bpy: ``kind`` is ``"python"`` (an interpreter with bpy) or
    ``"blender"`` (the Blender executable, run in background mode)."""

    exe: str
    kind: str
    source: str  # where it was found: "HOCONV_BLENDER", "venv", ...

    def command(self, script: Path, arg: str) -> list[str]:
        if self.kind == "python":
            # not -I: that would also ignore PYTHONHASHSEED, which FBX object ids depend on
            return [self.exe, "-s", str(script), "--", arg]
        return [self.exe, "--background", "--factory-startup", "-noaudio", "--python-use-system-env",
                "--python-exit-code", "1", "--python", str(script), "--", arg]


# ---------------------------------------------------------------------------------------------
# locating / installing
# ---------------------------------------------------------------------------------------------
def venv_dir() -> Path:
    env = os.environ.get("HOCONV_BLENDER_VENV")
    if env:
        return Path(env).expanduser()
    cache = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(cache) / "hoconv" / "blender-venv"


def _venv_python(d: Path) -> Path:
    return d / ("Scripts/python.exe" if os.name == "nt" else "bin/python")


def _from_env(value: str) -> Blender:
    p = Path(value).expanduser()
    if p.is_dir():
        exe = _venv_python(p)
        if not exe.is_file():
            raise BlenderError(f"HOCONV_BLENDER={value} is a directory without {exe.relative_to(p)}; "
                               f"point it at a blender executable or a Python with bpy")
        return Blender(str(exe), "python", "HOCONV_BLENDER")
    exe = shutil.which(value) if not p.is_file() else str(p)
    if not exe:
        raise BlenderError(f"HOCONV_BLENDER={value} does not exist; point it at a blender executable "
                           f"or a Python with bpy (or unset it to let hoconv install bpy)")
    kind = "python" if Path(exe).name.lower().startswith("python") else "blender"
    return Blender(exe, kind, "HOCONV_BLENDER")


def _install_allowed() -> bool:
    return os.environ.get("HOCONV_BLENDER_INSTALL", "1").strip().lower() not in ("0", "no", "false", "off")


def _base_python() -> str | None:
    """A Python 3.11 to build the venv with (bpy 5 wheels are cp311 only)."""
    env = os.environ.get("HOCONV_BLENDER_PYTHON")
    if env:
        return env
    if sys.version_info[:2] == BPY_PYTHON:
        return sys.executable
    return shutil.which(f"python{BPY_PYTHON[0]}.{BPY_PYTHON[1]}")


def _note(msg: str):
    """Progress notes go to a terminal only (never into pipes or logs of quiet runs)."""
    from hoconv.progress import QUIET

    if sys.stderr.isatty() and not QUIET[0]:
        sys.stderr.write(f"hoconv: {msg}\n")
        sys.stderr.flush()


def _last_line(text: str) -> str:
    lines = [ln.strip() for ln in (text or "").splitlines() if ln.strip()]
    for ln in reversed(lines):  # prefer pip's "ERROR: ..." line
        if ln.startswith("ERROR"):
            return ln
    return lines[-1] if lines else "(no output)"


def _run_quiet(cmd: list[str], timeout: float, show: bool) -> subprocess.CompletedProcess:
    if show:  # pip draws its progress on the terminal (stderr: stdout may be hoconv's --json)
        r = subprocess.run(cmd, stdout=sys.stderr.fileno(), stderr=sys.stderr.fileno(), text=True, timeout=timeout)
        r.stdout, r.stderr = "", f"exit {r.returncode}, see pip's output above"
        return r
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


def bpy_requirement() -> str:
    return os.environ.get("HOCONV_BPY_REQUIREMENT", "").strip() or BPY_REQUIREMENT


def _check_venv(d: Path) -> bool:
    return (d / MARKER).is_file() and _venv_python(d).is_file()


def _create_venv(d: Path):
    req = bpy_requirement()
    base = _base_python()
    if base is None:
        raise BlenderError(f"{INSTALL_HINT} (no Python {BPY_PYTHON[0]}.{BPY_PYTHON[1]} found for the bpy venv; "
                           f"set HOCONV_BLENDER_PYTHON=/path/to/python3.11)")
    show = sys.stderr.isatty()
    timeout = float(os.environ.get("HOCONV_BLENDER_INSTALL_TIMEOUT", "1800"))
    if d.exists():  # an earlier attempt did not finish
        shutil.rmtree(d)
    d.parent.mkdir(parents=True, exist_ok=True)
    _note(f"FBX support needs Blender: installing {req} (~370 MB download) into {d} (one time)")
    t0 = time.monotonic()
    try:
        r = _run_quiet([base, "-m", "venv", str(d)], 300, False)
        if r.returncode != 0:
            raise BlenderError(f"{INSTALL_HINT} (creating the venv {d} failed: {_last_line(r.stderr or r.stdout)})")
        py = str(_venv_python(d))
        cmd = [py, "-m", "pip", "install", "--disable-pip-version-check", "--no-input", req]
        if not show:
            cmd.insert(4, "--quiet")
        r = _run_quiet(cmd, timeout, show)
        if r.returncode != 0:
            raise BlenderError(f"{INSTALL_HINT} (pip install {req} failed: "
                               f"{_last_line((r.stderr or '') + (r.stdout or ''))})")
        r = _run_quiet([py, "-I", "-c", "import bpy, sys; sys.stdout.write(bpy.app.version_string)"], 300, False)
        if r.returncode != 0:
            raise BlenderError(f"{INSTALL_HINT} (bpy was installed into {d} but does not import: "
                               f"{_last_line(r.stderr)})")
    except subprocess.TimeoutExpired as e:
        shutil.rmtree(d, ignore_errors=True)
        raise BlenderError(f"{INSTALL_HINT} (installing bpy timed out after {e.timeout:.0f} s)") from None
    except BaseException:
        shutil.rmtree(d, ignore_errors=True)
        raise
    (d / MARKER).write_text(json.dumps({"bpy": r.stdout.strip(), "requirement": req,
                                        "python": base}) + "\n")
    _note(f"installed Blender {r.stdout.strip()} in {time.monotonic() - t0:.0f} s")


def ensure_blender() -> Blender:
    """The Blender to use, installing bpy into the private venv on first use.

    Raises :class:`BlenderError` (exit 2, one line, saying how to get Blender) if there is none
    and it cannot be installed."""
    env = os.environ.get("HOCONV_BLENDER", "").strip()
    if env:
        return _from_env(env)
    d = venv_dir()
    if _check_venv(d):
        return Blender(str(_venv_python(d)), "python", "venv")
    if not _install_allowed():
        raise BlenderError(f"{INSTALL_HINT} (no bpy venv at {d}, and HOCONV_BLENDER_INSTALL=0 forbids installing one)")
    try:
        d.parent.mkdir(parents=True, exist_ok=True)
        lock = open(d.parent / f"{d.name}.lock", "w")
    except OSError as e:
        raise BlenderError(f"{INSTALL_HINT} (cannot create {d.parent}: {e.strerror})") from None
    with lock:
        if fcntl is not None:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                _note(f"waiting for another hoconv to finish installing Blender into {d}")
                fcntl.flock(lock, fcntl.LOCK_EX)
        try:
            if not _check_venv(d):  # someone else may have finished while we waited
                _create_venv(d)
        finally:
            if fcntl is not None:
                fcntl.flock(lock, fcntl.LOCK_UN)
    return Blender(str(_venv_python(d)), "python", "venv")


def blender_problem() -> str | None:
    """Why Blender cannot be used (None: it can), without installing anything."""
    env = os.environ.get("HOCONV_BLENDER", "").strip()
    if env:
        try:
            _from_env(env)
        except BlenderError as e:
            return str(e)
        return None
    d = venv_dir()
    if _check_venv(d):
        return None
    if not _install_allowed():
        return f"no bpy venv at {d} and HOCONV_BLENDER_INSTALL=0"
    if _base_python() is None:
        return f"no Python {BPY_PYTHON[0]}.{BPY_PYTHON[1]} to install bpy with"
    return None


# ---------------------------------------------------------------------------------------------
# running
# ---------------------------------------------------------------------------------------------
def timeout_seconds() -> float:
    raw = os.environ.get("HOCONV_BLENDER_TIMEOUT", "").strip()
    if not raw:
        return DEFAULT_TIMEOUT
    try:
        t = float(raw)
    except ValueError:
        raise UsageError(f"HOCONV_BLENDER_TIMEOUT={raw!r} is not a number of seconds") from None
    if not t > 0:
        raise UsageError(f"HOCONV_BLENDER_TIMEOUT={raw!r} must be positive")
    return t


def _kill_group(proc: subprocess.Popen):
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except (ProcessLookupError, PermissionError, AttributeError):  # AttributeError: no killpg (Windows)
        pass
    try:
        proc.kill()
    except ProcessLookupError:
        pass


def _signal_name(code: int) -> str:
    try:
        return signal.Signals(-code).name
    except ValueError:
        return f"signal {-code}"


def run_script(name: str, args: dict, *, what: str, path=None, blender: Blender | None = None,
               timeout: float | None = None) -> dict:
    """Run ``bscripts/<name>.py`` in Blender with ``args`` (JSON) and return its JSON result.

    ``what`` names the job for messages ("importing the FBX"); ``path`` is the file the
    messages are about. Raises BlenderError on any failure, crash or timeout."""
    blender = blender or ensure_blender()
    timeout = timeout_seconds() if timeout is None else timeout
    script = BSCRIPTS / f"{name}.py" if not os.path.isabs(name) else Path(name)
    with tempfile.TemporaryDirectory(prefix="hoconv-blender-") as tmp:
        result = Path(tmp) / "result.json"
        payload = dict(args, result=str(result))
        env = dict(os.environ)
        # the bpy interpreter must not see this environment's packages or startup hooks
        for k in ("PYTHONPATH", "PYTHONHOME", "PYTHONSTARTUP", "PYTHONUSERBASE"):
            env.pop(k, None)
        env["PYTHONNOUSERSITE"] = "1"
        env["PYTHONHASHSEED"] = "0"  # Blender's FBX exporter derives object ids from hash(): same bytes each run
        env["PYTHONDONTWRITEBYTECODE"] = "1"
        cmd = blender.command(script, json.dumps(payload))
        try:
            proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                    text=True, errors="replace", env=env, cwd=tmp, start_new_session=True)
        except OSError as e:
            raise BlenderError(f"cannot start Blender ({blender.exe}): {e.strerror}; {INSTALL_HINT}", path) from None
        try:
            out, err = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            _kill_group(proc)
            proc.communicate()
            raise BlenderError(f"Blender did not finish {what} within {timeout:g} s and was stopped "
                               f"(set HOCONV_BLENDER_TIMEOUT to allow longer)", path) from None
        except BaseException:
            _kill_group(proc)
            proc.communicate()
            raise
        data = None
        if result.is_file():
            try:
                data = json.loads(result.read_text())
            except (OSError, ValueError):
                data = None
        if isinstance(data, dict) and data.get("error"):
            if data.get("kind") == "input":
                raise BlenderError(data["error"], path)
            raise BlenderError(f"Blender failed while {what}: {data['error']}", path)
        if proc.returncode < 0:
            raise BlenderError(f"Blender crashed ({_signal_name(proc.returncode)}) while {what}", path)
        if proc.returncode != 0 or not isinstance(data, dict):
            detail = _last_line(err if err.strip() else out)
            raise BlenderError(f"Blender failed while {what} (exit {proc.returncode}): {detail[:300]}", path)
        data.setdefault("log", [])
        return data
