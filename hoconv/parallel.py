"""Independent pieces of work spread over the machine's cores.

:func:`map_blocks` runs a function on each item of a list and returns the results in order, the
items dealt out in shares, one per worker (in turn, or by an estimated cost per item): the first
share in this process, the others in forked child processes (Linux), their results pickled back
through pipes. Every item is computed by the same code on the same inputs wherever it runs, so
the result does not depend on the number of workers (byte-identical outputs with one worker or
many). The work runs in this process alone when

* the number of workers is 1 (``hoconv IN OUT --jobs N``, ``hoconv.convert(..., jobs=N)``,
  :class:`using`, or ``HOCONV_JOBS=N``; default: the cores this process may run on),
* the platform has no ``fork`` (macOS's system libraries are not fork-safe, Windows has none),
* other Python threads are running (forking a threaded process can deadlock in the child),
* this process is itself a worker, or is working on its own share of a call (no nesting: the
  cores are busy), or there is only one item.

A worker that fails (an exception, a signal) is not trusted: its items are computed again in this
process, so an error surfaces here with its own traceback. A worker that has not finished long
after it should have (:data:`STALL_FACTOR` times the time its share was expected to take, from how
long this process took over its own, and at least :data:`STALL_MIN` seconds) is taken to be stuck
(a native library waiting for a thread a fork did not copy): it is ended and its items are
computed here, with a warning; the result is the same.
"""
from __future__ import annotations

import os
import pickle
import select
import signal
import sys
import threading
import time
import warnings

_IN_WORKER = False
_BUSY = False          # this process is computing its own share of a map_blocks call


_JOBS: list = []       # the innermost :func:`using` setting, if any


class using:
    """``with parallel.using(n):`` -- :func:`map_blocks` uses ``n`` workers inside the block
    (``None``: the default), whatever ``HOCONV_JOBS`` says."""

    def __init__(self, n: int | None):
        if n is not None and (isinstance(n, bool) or not isinstance(n, int) or n < 1):
            from .errors import UsageError
            raise UsageError(f"jobs must be a whole number >= 1, not {n!r}")
        self.n = n

    def __enter__(self):
        _JOBS.append(self.n)
        return self

    def __exit__(self, *exc):
        _JOBS.pop()
        return False


def jobs() -> int:
    """The number of workers :func:`map_blocks` uses: a :func:`using` block's, else
    ``HOCONV_JOBS``, else the usable cores."""
    if _JOBS and _JOBS[-1] is not None:
        return _JOBS[-1]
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


def sharing() -> bool:
    """Whether this process is a worker of :func:`map_blocks` or is computing its own share of a
    call while workers run (either way the other cores are busy)."""
    return _IN_WORKER or _BUSY


def can_fork() -> bool:
    return (not _IN_WORKER and sys.platform.startswith("linux") and hasattr(os, "fork")
            and threading.active_count() == 1)


def _read_all(fd: int, deadline: float | None = None) -> bytes | None:
    """Everything written to pipe ``fd`` until it closes; None if that takes past ``deadline``
    (``time.monotonic()``)."""
    chunks = []
    while True:
        if deadline is not None:
            left = deadline - time.monotonic()
            if left <= 0 or not select.select([fd], [], [], left)[0]:
                return None
        b = os.read(fd, 1 << 20)
        if not b:
            break
        chunks.append(b)
    return b"".join(chunks)


_HEADER = 8                              # the byte length of a worker's result, before it


def _flush() -> None:
    for f in (sys.stdout, sys.stderr):   # (buffered output would be written twice)
        try:
            if f is not None:
                f.flush()
        except (OSError, ValueError):
            pass


TERM_WAIT = 2.0        # seconds a worker has to end (unwinding) once the parent gives up on the call
STALL_FACTOR = 20.0    # a worker still running this many times its expected time is stuck ...
STALL_MIN = 120.0      # ... and at least this many seconds after this process finished its share


def _terminated(signum, frame):
    raise SystemExit(1)


def _worker(wfd: int, fn, items, share, mask) -> None:
    """In the forked child: compute the share, write its pickled results (length first), leave
    at once without unwinding into the caller (``os._exit``; nothing flushed, no atexit)."""
    global _IN_WORKER
    code = 1
    try:
        # Ctrl-C, or the parent giving up on the call, ends a worker by an exception (its
        # ``finally`` blocks run: no temporary file is left behind); the parent kills a worker that
        # does not end within TERM_WAIT seconds (stuck in native code)
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, _terminated)
        signal.pthread_sigmask(signal.SIG_SETMASK, mask)
        _IN_WORKER = True
        data = pickle.dumps([fn(items[i]) for i in share], protocol=pickle.HIGHEST_PROTOCOL)
        view = memoryview(len(data).to_bytes(_HEADER, "little") + data)
        while view:
            view = view[os.write(wfd, view):]
        code = 0
    except BaseException:  # noqa: BLE001 - the parent sees a short result and computes the share
        pass
    finally:
        os._exit(code)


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
    cost = None if cost is None else [float(c) for c in cost]
    n = min(jobs() if workers is None else max(1, int(workers)), len(items))
    if n <= 1 or _BUSY or not can_fork():
        return [fn(x) for x in items]
    shares = [sh for sh in _shares(len(items), n, cost) if sh]
    n = len(shares)
    if n <= 1:
        return [fn(x) for x in items]
    _flush()
    children = []                       # (pid, read end, share index): not yet reaped
    out = [None] * n
    try:
        for r in range(1, n):
            # no Ctrl-C between the fork and the bookkeeping (nor in the child before it has left
            # the caller's frames): blocked around the fork, the child then resets its handler
            old = signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGINT})
            pid, rfd, wfd = -1, -1, -1
            try:
                rfd, wfd = os.pipe()
                with warnings.catch_warnings():
                    # (Python >= 3.12 warns on fork with native threads, e.g. BLAS or open3d
                    # pools, idle here; HOCONV_JOBS=1 avoids the fork altogether)
                    warnings.simplefilter("ignore", DeprecationWarning)
                    pid = os.fork()
                if pid == 0:
                    os.close(rfd)
                    _worker(wfd, fn, items, shares[r], old)     # never returns
                children.append((pid, rfd, r))
            except OSError:             # no more processes or pipes: this process does the rest
                if rfd >= 0:
                    os.close(rfd)
                break
            finally:
                if pid != 0:
                    if wfd >= 0:
                        os.close(wfd)
                    signal.pthread_sigmask(signal.SIG_SETMASK, old)
        _BUSY = True
        t0 = time.monotonic()
        try:
            out[0] = [fn(items[i]) for i in shares[0]]
        finally:
            _BUSY = False
        done = time.monotonic()
        # how long each worker's share should take, from this process's own (by the estimated
        # costs, or by the number of items)
        weight = [sum(cost[i] for i in sh) if cost is not None else float(len(sh)) for sh in shares]
        per = (done - t0) / max(weight[0], 1e-12) if weight[0] > 0 else 0.0
        stuck = []
        while children:
            pid, rfd, r = children[0]
            data = _read_all(rfd, done + max(STALL_MIN, STALL_FACTOR * per * weight[r]))
            if data is None:            # stuck: ended below (_stop), its share computed here
                stuck.append(r)
                _stop([children.pop(0)])
                continue
            os.close(rfd)
            try:
                os.waitpid(pid, 0)
            except ChildProcessError:   # (a host that ignores SIGCHLD reaps its children itself)
                pass
            children.pop(0)
            size = int.from_bytes(data[:_HEADER], "little") if len(data) >= _HEADER else -1
            out[r] = pickle.loads(data[_HEADER:]) if size == len(data) - _HEADER else None
        if stuck:
            warnings.warn(f"hoconv: {len(stuck)} worker process(es) stopped making progress and were ended; "
                          "their share was computed in this process (same result)", RuntimeWarning, stacklevel=2)
        for r in range(1, n):
            if out[r] is None:          # the worker failed: this process computes (and raises)
                out[r] = [fn(items[i]) for i in shares[r]]
        result = [None] * len(items)
        for sh, res in zip(shares, out):
            for i, y in zip(sh, res):
                result[i] = y
        return result
    finally:
        _stop(children)


def _stop(children) -> None:
    """The call is given up on (an error or Ctrl-C here): no worker outlives it. Each is asked
    to end (SIGTERM: it unwinds, removing its temporary files), then killed if still running after
    :data:`TERM_WAIT` seconds."""
    for pid, _rfd, _r in children:
        try:
            os.kill(pid, signal.SIGTERM)
        except OSError:
            pass
    deadline = time.monotonic() + TERM_WAIT
    for pid, rfd, _r in children:
        try:
            os.close(rfd)               # (a worker writing its result gets EPIPE and ends)
        except OSError:
            pass
        try:
            while os.waitpid(pid, os.WNOHANG)[0] == 0:
                if time.monotonic() > deadline:
                    os.kill(pid, signal.SIGKILL)
                    os.waitpid(pid, 0)
                    break
                time.sleep(0.005)
        except OSError:                 # already reaped (a host ignoring SIGCHLD), or gone
            pass
