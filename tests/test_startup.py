"""hoconv's start-up: numpy's optional submodules that scipy's array-API shim imports for
nothing are deferred, and stay fully usable."""
import subprocess
import sys


def _run(code: str) -> str:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()


def test_scipy_sparse_after_hoconv_does_not_run_numpy_f2py_or_testing():
    out = _run("import sys, hoconv, scipy.sparse; "
               "print(*(type(sys.modules[n]).__name__ for n in ('numpy.f2py', 'numpy.testing')), "
               "'charset_normalizer' in sys.modules, 'unittest' in sys.modules)")
    assert out == ["_LazyModule", "_LazyModule", "False", "False"]


def test_deferred_submodules_work_when_used():
    out = _run("import hoconv, numpy, numpy.testing as nt, scipy.sparse; nt.assert_allclose(1.0, 1.0); "
               "import numpy.f2py; print(numpy.ma.masked_array([1, 2], mask=[0, 1]).sum(), "
               "numpy.polynomial.Polynomial([1, 2])(2), callable(numpy.f2py.run_main), numpy.f2py is numpy.f2py)")
    assert out == ["1", "5.0", "True", "True"]


def test_already_imported_modules_are_left_alone():
    out = _run("import sys, numpy.testing, hoconv; "
               "print(*(type(sys.modules[n]).__name__ for n in ('numpy.testing', 'numpy.ma')))")
    assert out == ["module", "_LazyModule"]
