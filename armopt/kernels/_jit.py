"""numba options shared by every kernel module, and the on-disk cache's invalidation across modules.

numba's cache (``cache=True``) keys each compiled function by the source file it is defined in, so
a kernel in one module that calls a kernel in another (every collision and IK kernel calls the
forward kinematics of :mod:`armopt.kernels.kinematics`) would keep stale machine code after only
the callee's file changed. The locators installed here stamp every function of this package with
the modification times and sizes of *all* its modules: changing any kernel file recompiles them all.
"""

from __future__ import annotations

import os
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent


def _package_stamp() -> tuple:
    return tuple((p.name, p.stat().st_mtime, p.stat().st_size) for p in sorted(_PACKAGE.glob("*.py")))


def _install_locators() -> None:
    try:
        from numba.core import caching
    except ImportError:  # pragma: no cover
        return
    bases = [getattr(caching, n, None) for n in ("UserProvidedCacheLocator", "InTreeCacheLocator")]
    impl = getattr(caching, "CacheImpl", None)
    if impl is None or not all(bases) or not hasattr(impl, "_locator_classes"):  # pragma: no cover - another numba
        return
    new = []
    for base in bases:

        class _PackageLocator(base):  # type: ignore[valid-type, misc]
            def get_source_stamp(self):
                return _package_stamp()

            @classmethod
            def from_function(cls, py_func, py_file):
                if Path(os.path.abspath(py_file)).parent != _PACKAGE:
                    return None
                return super().from_function(py_func, py_file)

        _PackageLocator.__name__ = f"ArmoptPackage{base.__name__}"
        new.append(_PackageLocator)
    if not any(c.__name__.startswith("ArmoptPackage") for c in impl._locator_classes):
        impl._locator_classes[:0] = new


_install_locators()

#: Options of every armopt kernel.
JIT = dict(cache=True, nogil=True)
