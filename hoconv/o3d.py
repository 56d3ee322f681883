"""open3d, loaded so that hoconv can still fork.

hoconv spreads work over the cores by forking (:mod:`hoconv.parallel`), and the workers query
open3d (``RaycastingScene``). open3d runs its parallel loops on oneTBB, whose worker threads a
fork does not copy: a child whose parent had used them can wait forever for one of them inside
``Tensor::To`` (seen here: a 100x conversion hung in ``tbb::detail::r1::wait_on_address``). oneTBB
sizes its thread pool once, from the CPU affinity of the thread that first uses it, so open3d is
loaded and its pool started while this thread is pinned to one CPU (its affinity restored
right after): the pool then has no worker threads to lose, and the parallelism hoconv wants comes
from its own processes. :func:`core` loads only the compiled module (``RaycastingScene``,
``Tensor``) without the package's Python ``__init__``, which also imports the visualisation
stack (dash, plotly, IPython; ~0.5 s of the ~0.85 s import); :func:`full` is ``import open3d``.
A process that ran open3d's parallel loops before hoconv loaded it keeps the pool it has.

The cost: open3d's own loops run on one core in every hoconv process (a query alone in a process
takes up to ~1.8x as long on 2 cores). hoconv's conversions spread their queries over processes
instead (measured on the phone example: within 4 % of before); training and the simulator,
whose open3d work is a small share, measured within noise.
"""
from __future__ import annotations

import contextlib
import os
import sys

_CORE = None
_FULL = None
_STARTED = False      # open3d's thread pool was started by this module


@contextlib.contextmanager
def _one_cpu():
    """This thread pinned to one of its CPUs (restored afterwards; nothing where affinity is not
    supported)."""
    try:
        cpus = os.sched_getaffinity(0)
    except (AttributeError, OSError):
        yield
        return
    pinned = False
    if len(cpus) > 1:
        try:
            os.sched_setaffinity(0, {min(cpus)})
            pinned = True
        except OSError:
            pass
    try:
        yield
    finally:
        if pinned:
            try:
                os.sched_setaffinity(0, cpus)
            except OSError:      # (the CPUs it had are gone: every CPU it may have now)
                try:
                    os.sched_setaffinity(0, range(os.cpu_count() or 1))
                except OSError:
                    pass


def _start_pool(mod) -> None:
    """One parallel open3d loop (a float32 -> float64 conversion large enough to be split), so
    that oneTBB sizes its pool now (once per process; a pool already started by open3d's use
    before hoconv loaded it stays as it is)."""
    global _STARTED
    if _STARTED:
        return
    import numpy as np

    try:
        mod.core.Tensor(np.zeros((1 << 16, 3), np.float32)).to(mod.core.float64)
    except Exception:  # noqa: BLE001 - tried again on the next load (still pinned then)
        return
    _STARTED = True


def core():
    """open3d's compiled module (``t.geometry.RaycastingScene``, ``core.Tensor``); registered as
    ``open3d.pybind`` so that a later ``import open3d`` reuses it; any problem falls back to
    :func:`full`."""
    global _CORE
    if _CORE is not None:
        return _CORE
    mod = sys.modules.get("open3d.pybind")
    if mod is None and "open3d" not in sys.modules:
        try:
            import importlib.machinery
            import importlib.util

            spec = importlib.util.find_spec("open3d")
            where = list(spec.submodule_search_locations or []) if spec else []
            files = sorted(f for f in (os.listdir(where[0]) if where else [])
                           if f.startswith("pybind.") and f.endswith(importlib.machinery.EXTENSION_SUFFIXES[0]))
            if files and not os.path.isdir(os.path.join(where[0], "cuda")):
                path = os.path.join(where[0], files[0])
                loader = importlib.machinery.ExtensionFileLoader("open3d.pybind", path)
                mspec = importlib.util.spec_from_file_location("open3d.pybind", path, loader=loader)
                os.environ.setdefault("TCM_ENABLE", "1")  # as open3d/__init__ does
                with _one_cpu():
                    mod = importlib.util.module_from_spec(mspec)
                    sys.modules["open3d.pybind"] = mod
                    loader.exec_module(mod)
                    _start_pool(mod)
        except Exception:  # noqa: BLE001 - the ordinary import below
            sys.modules.pop("open3d.pybind", None)
            mod = None
    if mod is None or not hasattr(mod, "t"):
        mod = full()
    elif not _STARTED:      # (imported before hoconv loaded it: its pool, if not started yet)
        with _one_cpu():
            _start_pool(mod)
    _CORE = mod
    return mod


def full():
    """``import open3d`` (the whole package), its thread pool started on one CPU the first time."""
    global _FULL
    if _FULL is not None:
        return _FULL
    with _one_cpu() if not _STARTED else contextlib.nullcontext():
        import open3d

        _start_pool(open3d)
    _FULL = open3d
    return open3d
