"""hoconv.parallel: work spread over forked processes gives the serial result, in order, on any
number of workers; failures surface in the calling process; no fork where it is unsafe."""
from __future__ import annotations

import os
import sys
import threading

import numpy as np
import pytest

from hoconv import load_rig, parallel
from hoconv_plugins.synthesis import geometry as geo
from hoconv_plugins.synthesis.metrics import Penetration

linux = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="fork workers are Linux only")


def _square(x):
    return x * x


@pytest.mark.parametrize("workers", [1, 2, 3, 7])
def test_results_in_order_on_any_number_of_workers(workers):
    items = list(range(11))
    assert parallel.map_blocks(_square, items, workers=workers) == [x * x for x in items]
    assert parallel.map_blocks(_square, [], workers=workers) == []


@linux
def test_items_run_in_other_processes_unless_one_job(monkeypatch):
    me = os.getpid()
    pids = parallel.map_blocks(lambda _x: os.getpid(), range(4), workers=2)
    assert pids[0] == me and pids[2] == me      # item i goes to worker i mod 2
    assert pids[1] != me and pids[1] == pids[3]
    monkeypatch.setenv("HOCONV_JOBS", "1")
    assert parallel.jobs() == 1
    assert set(parallel.map_blocks(lambda _x: os.getpid(), range(4))) == {me}
    monkeypatch.setenv("HOCONV_JOBS", "3")
    assert parallel.jobs() == 3


@linux
def test_no_fork_while_other_threads_run():
    me = os.getpid()
    stop = threading.Event()
    t = threading.Thread(target=stop.wait)
    t.start()
    try:
        assert set(parallel.map_blocks(lambda _x: os.getpid(), range(4), workers=2)) == {me}
    finally:
        stop.set()
        t.join()


@linux
def test_no_nested_workers():
    me = os.getpid()

    def inner(_x):
        return parallel.map_blocks(lambda _y: os.getpid(), range(2), workers=2)

    res = parallel.map_blocks(inner, range(2), workers=2)
    assert set(res[0]) == {me}                   # this process's own share: the cores are busy
    assert len(set(res[1])) == 1 and res[1][0] != me   # a worker does not fork either
    assert len(set(inner(0))) == 2               # outside a call it does


@linux
def test_shares_follow_the_cost_estimate():
    me = os.getpid()
    cost = [1, 1, 1, 10, 1, 1]                   # item 3 alone costs more than the rest
    pids = parallel.map_blocks(lambda _x: os.getpid(), range(6), workers=2, cost=cost)
    assert pids[3] == me and all(p != me for i, p in enumerate(pids) if i != 3)
    assert parallel.map_blocks(_square, range(6), workers=2, cost=cost) == [x * x for x in range(6)]


@linux
def test_a_failing_worker_raises_here_with_the_error():
    def boom(x):
        if x == 3:
            raise ValueError(f"item {x} is bad")
        return x

    with pytest.raises(ValueError, match="item 3 is bad"):
        parallel.map_blocks(boom, range(4), workers=2)   # item 3 runs in the worker first


@linux
def test_a_worker_killed_by_a_signal_is_redone_here():
    def die_in_worker(x):
        if parallel.in_worker():
            os.kill(os.getpid(), 9)
        return x + 100

    assert parallel.map_blocks(die_in_worker, range(5), workers=3) == [100, 101, 102, 103, 104]


@linux
def test_works_when_the_host_ignores_sigchld_or_has_no_stdout(monkeypatch):
    import signal

    old = signal.signal(signal.SIGCHLD, signal.SIG_IGN)   # children reaped by the kernel: ECHILD
    try:
        assert parallel.map_blocks(_square, range(6), workers=3) == [x * x for x in range(6)]
    finally:
        signal.signal(signal.SIGCHLD, old)
    monkeypatch.setattr(sys, "stdout", None)
    assert parallel.map_blocks(_square, range(4), workers=2) == [0, 1, 4, 9]


@linux
def test_no_worker_is_left_behind():
    import glob

    def fds():
        return len(glob.glob(f"/proc/{os.getpid()}/fd/*"))

    def children():
        me = str(os.getpid())
        out = set()
        for st in glob.glob("/proc/[0-9]*/stat"):
            try:
                f = open(st).read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if f[1] == me:
                out.add(st)
        return out

    before, kids = fds(), children()
    for _ in range(5):
        parallel.map_blocks(_square, range(8), workers=4)
    with pytest.raises(ZeroDivisionError):
        parallel.map_blocks(lambda x: 1 // (x - 6), range(8), workers=4)
    assert fds() == before and children() == kids    # no open pipe, no child process (nor zombie)


def _write_slowly(item):
    import time

    from hoconv.asset import atomic_output
    folder, i = item
    if i == 0:                      # this process's share: fails while the worker writes
        time.sleep(0.3)
        raise ValueError("no")
    with atomic_output(folder / f"out{i}.bin") as tmp:
        tmp.write_bytes(b"partial")
        time.sleep(30)


@linux
def test_a_worker_is_ended_cleanly_when_this_process_fails(tmp_path):
    """This process's share fails while a worker is writing through a temporary file: the call
    raises at once, and the worker, asked to end, unwinds: no temporary file is left behind."""
    import time
    t = time.monotonic()
    with pytest.raises(ValueError, match="no"):
        parallel.map_blocks(_write_slowly, [(tmp_path, 0), (tmp_path, 1)], workers=2)
    assert time.monotonic() - t < parallel.TERM_WAIT + 1.0
    assert list(tmp_path.iterdir()) == []


@linux
def test_large_results_come_back_whole():
    out = parallel.map_blocks(lambda k: np.full(300_000, float(k)), range(3), workers=3)
    assert [float(a[-1]) for a in out] == [0.0, 1.0, 2.0] and all(len(a) == 300_000 for a in out)


def test_penetration_is_the_same_on_one_or_several_workers(monkeypatch):
    import trimesh

    rig = load_rig("adult_right")
    box = trimesh.creation.box(extents=(0.2, 0.02, 0.2))
    box.apply_translation((0.0, -0.02, -0.1))
    sdf = geo.ObjectSDF([("box", np.asarray(box.vertices), np.asarray(box.faces))])
    rng = np.random.default_rng(5)
    T = 4 * Penetration.BLOCK + 7                # enough blocks to spread
    P = np.zeros((T, 26))
    P[:, 6:] = rng.uniform(-0.2, 0.6, size=(T, 20))
    P[:, 1] = np.linspace(-0.01, 0.06, T)
    tf = np.repeat(np.eye(4)[None, None], T, 0)
    got = {}
    for jobs in ("1", "2", "3"):
        monkeypatch.setenv("HOCONV_JOBS", jobs)
        pen = Penetration(rig, sdf)
        got[jobs] = (pen.of_poses(P, np.eye(3), tf), pen.per_frame(geo.joint_world(rig, P, np.eye(3)), tf))
    assert np.array_equal(got["1"][1], got["1"][0])     # poses in, or their joint transforms
    for jobs in ("2", "3"):
        assert np.array_equal(got[jobs][0], got["1"][0]) and np.array_equal(got[jobs][1], got["1"][0])
    d = got["1"][0]
    assert d.max() > 0.005 and d.min() < 0.5 * d.max()   # the hand goes into the box by varying depths
    jw = geo.joint_world(rig, P[::13], np.eye(3))
    want = [max(0.0, -float(sdf.sd(rig.skin(jw[i]), tf[0]).min())) for i in range(len(jw))]
    np.testing.assert_allclose(d[::13], want, atol=1e-6)


def test_open3d_is_loaded_without_a_thread_pool_to_lose_in_a_fork():
    # oneTBB's worker threads do not survive a fork (a worker could wait for one forever):
    # hoconv.o3d loads open3d with its pool sized on one CPU, so queries on every core
    # (nthreads=0) start no thread, and a forked child's queries finish; the loading thread gets
    # its CPUs back
    import subprocess
    import sys

    code = """
import os, numpy as np
from hoconv import o3d
n0 = len(os.listdir('/proc/self/task'))
a0 = os.sched_getaffinity(0)
m = o3d.core()
sc = m.t.geometry.RaycastingScene()
rng = np.random.default_rng(0)
sc.add_triangles(m.core.Tensor(rng.random((300, 3)).astype(np.float32)),
                 m.core.Tensor(rng.integers(0, 300, (500, 3)).astype(np.uint32)))
q = m.core.Tensor(rng.random((20000, 3)).astype(np.float32))
for _ in range(3):
    sc.compute_occupancy(q, nthreads=0, nsamples=3)
    sc.compute_closest_points(q, nthreads=0)
n1 = len(os.listdir('/proc/self/task'))
pids = []
for _ in range(4):
    pid = os.fork()
    if pid == 0:
        sc.compute_occupancy(q, nthreads=0, nsamples=3)
        m.core.Tensor(np.zeros((1 << 16, 3), np.float32)).to(m.core.float64)
        os._exit(0)
    pids.append(pid)
print(n0, n1, all(os.waitpid(p, 0)[1] == 0 for p in pids), os.sched_getaffinity(0) == a0)
"""
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True).stdout.split()
    assert out[0] == out[1] and out[2] == "True" and out[3] == "True"   # (and its CPUs given back)


def _stuck_in_a_worker(x):
    import time

    if parallel.in_worker():
        time.sleep(600)                 # (a native wait that never returns, as after a bad fork)
    return x + 1


@linux
def test_a_stuck_worker_is_ended_and_its_share_computed_here(monkeypatch):
    import time
    import warnings

    monkeypatch.setattr(parallel, "STALL_MIN", 1.0)
    t = time.monotonic()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = parallel.map_blocks(_stuck_in_a_worker, list(range(6)), workers=3)
    assert out == [x + 1 for x in range(6)]
    assert time.monotonic() - t < 30
    assert any(issubclass(w.category, RuntimeWarning) and "stopped making progress" in str(w.message) for w in caught)
    with pytest.raises(ChildProcessError):   # (both ended and reaped)
        os.waitpid(-1, os.WNOHANG)
