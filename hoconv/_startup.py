"""Start-up cost of the scientific stack, kept off a conversion's clock.

scipy (1.17) builds its array-API shim, ``scipy._lib.array_api_compat.numpy``, when any of its
subpackages is first imported, by copying numpy's namespace: ``from numpy import *`` and
``hasattr(numpy, name)`` for every name ``dir(numpy)`` lists. numpy imports its optional
submodules on first attribute access, so that copy imports ``numpy.f2py`` (with
``charset_normalizer``), ``numpy.testing`` (with ``unittest``), ``numpy.ma`` and
``numpy.polynomial``: ~0.12 s of every conversion (its skinning matrices are ``scipy.sparse``),
none of it used, and none of it part of the array API the shim stands for.
:func:`scipy_sparse` imports ``scipy.sparse`` with those four names left out of ``numpy.__all__``
and ``dir(numpy)`` for the moment of that import (numpy itself and its submodules are untouched:
whoever uses them imports them as usual).
"""
from __future__ import annotations

import contextlib
import sys

#: numpy's optional submodules that scipy's shim would import for nothing
EXTRAS = ("f2py", "testing", "ma", "polynomial")


@contextlib.contextmanager
def _numpy_namespace_without_extras():
    import numpy

    names, listing = numpy.__dict__.get("__all__"), numpy.__dict__.get("__dir__")
    if not isinstance(names, list) or not callable(listing):
        yield
        return
    numpy.__all__ = [n for n in names if n not in EXTRAS]
    numpy.__dir__ = lambda: [n for n in listing() if n not in EXTRAS]
    try:
        yield
    finally:
        numpy.__all__, numpy.__dir__ = names, listing


def scipy_sparse():
    """``scipy.sparse`` (imported without scipy's shim importing numpy's :data:`EXTRAS`, if scipy
    has not built the shim yet)."""
    mod = sys.modules.get("scipy.sparse")
    if mod is not None:
        return mod
    with _numpy_namespace_without_extras() if "scipy._lib._array_api" not in sys.modules \
            else contextlib.nullcontext():
        from scipy import sparse
    return sparse
