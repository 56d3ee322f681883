"""Start-up cost of the scientific stack, kept off a conversion's clock.

scipy (1.17) builds its array-API shim, ``scipy._lib.array_api_compat.numpy``, by copying every
public name of numpy, asking ``hasattr(numpy, name)`` for each name ``dir(numpy)`` lists. numpy
imports its optional submodules on first attribute access, so that one loop imports ``numpy.f2py``
(with ``charset_normalizer``), ``numpy.testing`` (with ``unittest``), ``numpy.ma`` and
``numpy.polynomial``: ~0.12 s of every ``hoconv`` run that touches ``scipy.sparse`` (skinning
matrices), none of it used. :func:`defer_numpy_extras` registers those submodules with
:class:`importlib.util.LazyLoader` first: they are real modules that run their code on their
first attribute access (whoever uses them gets them as usual; scipy's copy only stores them).
"""
from __future__ import annotations

import importlib.util
import sys

#: numpy's optional submodules that scipy's shim imports for nothing
EXTRAS = ("numpy.f2py", "numpy.testing", "numpy.ma", "numpy.polynomial")


def defer_numpy_extras(names=EXTRAS) -> list[str]:
    """Register each of ``names`` not imported yet as a lazily loaded module (and as its
    parent's attribute, as an import would); returns the ones registered. Anything unexpected
    leaves that module to the ordinary import."""
    import numpy  # noqa: F401 - the parent package first

    done = []
    for name in names:
        if name in sys.modules:
            continue
        try:
            spec = importlib.util.find_spec(name)
            if spec is None or spec.loader is None:
                continue
            spec.loader = importlib.util.LazyLoader(spec.loader)
            mod = importlib.util.module_from_spec(spec)
            sys.modules[name] = mod
            spec.loader.exec_module(mod)
            parent, _, child = name.rpartition(".")
            setattr(sys.modules[parent], child, mod)
            done.append(name)
        except Exception:  # noqa: BLE001 - the ordinary import then
            sys.modules.pop(name, None)
    return done
