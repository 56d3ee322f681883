"""Shared fixtures.

* ``assert_lossless(src, dst)``: the round-trip check of :mod:`lossless` (JSON trees equal up to
  what the container requires, accessor / bufferView / image bytes equal).
* ``khronos_dir`` / ``khronos_samples`` / ``khronos_sample`` (parametrised): the real Khronos
  sample GLBs in tests/data/khronos.
* ``node_clients``: the :mod:`clients` module (Khronos validator, three.js) after checking node
  and tests/js/node_modules are there. ``@pytest.mark.node`` does the same for a whole test.
  Skipped only when node is not on PATH and ``CI`` is unset; a missing node_modules always fails.
* ``cli``: run ``hoconv.cli.main(argv)`` in-process and get ``(exit_code, stdout, stderr)``.
* ``hoconv_exe``: the installed ``hoconv`` console script (for real subprocess runs).
"""
from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

TESTS = Path(__file__).resolve().parent
if str(TESTS) not in sys.path:  # helpers (lossless, clients, builders) import as top-level modules
    sys.path.insert(0, str(TESTS))

import clients  # noqa: E402
import lossless  # noqa: E402

KHRONOS_DIR = TESTS / "data" / "khronos"
KHRONOS_SAMPLES = sorted(KHRONOS_DIR.glob("*.glb"))


def pytest_configure(config):
    config.addinivalue_line(
        "markers", "node: needs node + tests/js/node_modules (Khronos validator, three.js); skipped only "
                   "if node is not on PATH outside CI")


def _require_node():
    if clients.node_executable() is None:
        if clients.in_ci():
            pytest.fail("node is not on PATH, and CI is set: the node client tests must run in CI")
        pytest.skip("node is not on PATH (install Node.js >= 18 and run 'npm ci --prefix tests/js')")
    why = clients.problem()
    if why:
        pytest.fail(why)


def pytest_runtest_setup(item):
    if item.get_closest_marker("node") is not None:
        _require_node()


@pytest.fixture
def node_clients():
    """The clients module, with node and the npm packages checked."""
    _require_node()
    return clients


@pytest.fixture
def assert_lossless():
    """``assert_lossless(src, dst)``: fail listing every difference a lossless copy must not have."""
    return lossless.assert_lossless


@pytest.fixture(scope="session")
def khronos_dir() -> Path:
    return KHRONOS_DIR


@pytest.fixture(scope="session")
def khronos_samples() -> list[Path]:
    if not KHRONOS_SAMPLES:
        pytest.fail(f"no Khronos samples in {KHRONOS_DIR}")
    return KHRONOS_SAMPLES


@pytest.fixture(params=KHRONOS_SAMPLES, ids=[p.name for p in KHRONOS_SAMPLES])
def khronos_sample(request) -> Path:
    return request.param


@pytest.fixture
def cli(capsys):
    """Run the CLI in-process: ``rc, out, err = cli("copy", a, b)``."""
    from hoconv.cli import main

    def run(*argv):
        capsys.readouterr()  # drop anything captured before
        rc = main([str(a) for a in argv])
        out, err = capsys.readouterr()
        return rc, out, err
    return run


@pytest.fixture(scope="session")
def hoconv_exe() -> str:
    """Path of the ``hoconv`` console script of this interpreter's environment."""
    for cand in (Path(sys.executable).parent / "hoconv", shutil.which("hoconv")):
        if cand and Path(cand).is_file():
            return str(cand)
    pytest.fail("the 'hoconv' console script is not installed (pip install -e '.[test]')")
