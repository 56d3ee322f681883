"""hoconv's start-up: scipy.sparse is imported without scipy's array-API shim importing numpy's
optional submodules, and numpy is left as it was."""
import subprocess
import sys


def _run(code: str) -> list:
    return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()


def test_scipy_sparse_is_imported_without_numpy_f2py_testing_ma():
    out = _run("import sys, numpy; from hoconv._startup import scipy_sparse; sp = scipy_sparse(); "
               "print(sp.csr_matrix([[1, 0], [0, 2]]).sum(), *(m in sys.modules for m in "
               "('numpy.f2py', 'numpy.testing', 'numpy.ma', 'numpy.polynomial', 'charset_normalizer')), "
               "sp is sys.modules['scipy.sparse'])")
    assert out == ["3", "False", "False", "False", "False", "False", "True"]


def test_numpy_namespace_is_restored_and_its_submodules_work():
    out = _run("import numpy; names = list(numpy.__all__); listing = dir(numpy); "
               "from hoconv._startup import scipy_sparse; scipy_sparse(); "
               "print(numpy.__all__ == names, dir(numpy) == listing, 'testing' in numpy.__all__, "
               "numpy.ma.masked_array([1, 2], mask=[0, 1]).sum(), numpy.polynomial.Polynomial([1, 2])(2)); "
               "import numpy.testing as nt, scipy.ndimage; nt.assert_allclose(1.0, 1.0)")
    assert out == ["True", "True", "True", "1", "5.0"]


def test_a_conversion_does_not_import_them():
    # the whole phone conversion, in process: numpy.f2py and numpy.testing never imported
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    out = _run("import sys, tempfile, os, warnings; warnings.simplefilter('ignore'); import hoconv; "
               f"d = tempfile.mkdtemp(); hoconv.convert({str(root / 'examples' / 'phone_dial.glb')!r}, "
               f"os.path.join(d, 'o.glb'), package={str(root / 'examples' / 'packages' / 'phone.hopkg')!r}, "
               "allow_unreachable=True, jobs=1); "
               "print(*(m in sys.modules for m in ('scipy.sparse', 'numpy.f2py', 'numpy.testing')))")
    assert out == ["True", "False", "False"]
