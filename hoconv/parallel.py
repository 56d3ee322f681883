"""Independent pieces of work spread over the machine's cores.

:func:`map_blocks` runs a function on each item of a list and returns the results in order, the
items dealt out in shares, one per worker (in turn, or by an estimated cost per item): the first
share in this process, the others in forked child processes (Linux), their results pickled back
through pipes. Every item is computed
by the same code on the same inputs wherever it runs, so the result does not depend on the number
of workers (byte-identical outputs on any machine). The work runs in this process alone when

* ``HOCONV_JOBS`` is 1 (``HOCONV_JOBS=N`` sets the number of workers; default: the cores this
  process may run on),
* the platform has no ``fork`` (macOS's system libraries are not fork-safe, Windows has none),
* other Python threads are running (forking a threaded process can deadlock in the child),
* this process is itself a worker, or is working on its own share of a call (no nesting: the
  cores are busy), or there is only one item.

A worker that fails (an exception, a signal) is not trusted: its items are computed again in this
process, so an error surfaces here with its own traceback.
"""
from __future__ import annotations

import os
import pickle
import sys
import threading

_IN_WORKER = False
_BUSY = False          # this process is computing its own share of a map_blocks call


def jobs() -> int:
    """The number of workers :func:`map_blocks` uses (``HOCONV_JOBS``, else the usable cores)."""
    env = os.environ.get("HOCONV_JOBS", "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            return 1
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def in_worker() -> bool:
    """Whether this process is a worker of :func:`map_blocks`."""
    return _IN_WORKER


def can_fork() -> bool:
    return (not _IN_WORKER and sys.platform.startswith("linux") and hasattr(os, "fork")
            and threading.active_count() == 1)


def _read_all(fd: int) -> bytes:
    chunks = []
    while True:
        b = os.read(fd, 1 << 20)
        if not b:
            break
        chunks.append(b)
    return b"".join(chunks)


def _shares(n_items: int, n: int, cost) -> list[list[int]]:
    """Item indices per worker: in turn (item i to worker i mod n: neighbouring items often cost
    alike), or with ``cost`` the costliest first, each to the least loaded worker so far."""
    if cost is None:
        return [list(range(r, n_items, n)) for r in range(n)]
    cost = [float(c) for c in cost]
    load = [0.0] * n
    shares = [[] for _ in range(n)]
    for i in sorted(range(n_items), key=lambda i: (-cost[i], i)):
        r = min(range(n), key=lambda r: (load[r], r))
        shares[r].append(i)
        load[r] += cost[i]
    return [sorted(sh) for sh in shares]


def map_blocks(fn, items, workers: int | None = None, cost=None) -> list:
    """``[fn(x) for x in items]``, the items spread over up to ``workers`` (default :func:`jobs`)
    processes (``cost``: an estimate per item, to balance the shares). While this process works
    on its own share, a nested call runs in it alone (the cores are busy)."""
    global _BUSY
    items = list(items)
    n = min(jobs() if workers is None else max(1, int(workers)), len(items))
    if n <= 1 or _BUSY or not can_fork():
        return [fn(x) for x in items]
    shares = [sh for sh in _shares(len(items), n, cost) if sh]
    n = len(shares)
    if n <= 1:
        return [fn(x) for x in items]
    sys.stdout.flush()
    sys.stderr.flush()
    children = []                       # (pid, read end, share index)
    try:
        for r in range(1, n):
            rfd, wfd = os.pipe()
            pid = os.fork()
            if pid == 0:                # the worker: compute its share, send it, leave at once
                code = 1
                try:
                    global _IN_WORKER
                    _IN_WORKER = True
                    os.close(rfd)
                    data = pickle.dumps([fn(items[i]) for i in shares[r]], protocol=pickle.HIGHEST_PROTOCOL)
                    view = memoryview(data)
                    while view:
                        view = view[os.write(wfd, view):]
                    code = 0
                except BaseException:  # noqa: BLE001 - reported by the exit status; redone by the parent
                    pass
                finally:
                    os._exit(code)
            os.close(wfd)
            children.append((pid, rfd, r))
        out = [None] * n
        _BUSY = True
        try:
            out[0] = [fn(items[i]) for i in shares[0]]
        finally:
            _BUSY = False
        for pid, rfd, r in children:
            data = _read_all(rfd)
            os.close(rfd)
            _, status = os.waitpid(pid, 0)
            ok = os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0
            out[r] = pickle.loads(data) if ok else None
        children = []
        for r in range(1, n):
            if out[r] is None:          # the worker failed: this process computes (and raises)
                out[r] = [fn(items[i]) for i in shares[r]]
        result = [None] * len(items)
        for sh, res in zip(shares, out):
            for i, y in zip(sh, res):
                result[i] = y
        return result
    finally:
        for pid, rfd, _r in children:   # interrupted: no worker outlives the call
            try:
                os.kill(pid, 9)
                os.waitpid(pid, 0)
            except OSError:
                pass
            try:
                os.close(rfd)
            except OSError:
                pass
