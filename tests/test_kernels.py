"""armopt.kernels.warm_up compiles every kernel, so the service's first plan does not."""

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent

PROBE = """
import importlib, pathlib, pkgutil, re, sys
import numba
from armopt import kernels

kernels.warm_up()
# The kernels called from Python: named in armopt outside armopt/kernels (the others are inner
# helpers, compiled into their callers; loaded from numba's cache they show no signature).
src = "\\n".join(p.read_text() for p in pathlib.Path(sys.argv[1]).rglob("*.py") if "kernels" not in p.parts)
for m in pkgutil.iter_modules(kernels.__path__):
    mod = importlib.import_module("armopt.kernels." + m.name)
    for name, obj in vars(mod).items():
        if isinstance(obj, numba.core.registry.CPUDispatcher) and obj.__module__ == mod.__name__:
            if re.search(r"\\b" + name + r"\\b", src) and not obj.signatures:
                print(mod.__name__ + "." + name)
"""


def test_warm_up_compiles_every_kernel():
    """In a fresh process (the test session has called every kernel by now): after warm_up, no
    kernel the rest of armopt calls is left uncompiled (the exact check's triage and the jerk
    timing's kernels were compiled inside the first plan that needed them, up to 8 s cold)."""
    r = subprocess.run([sys.executable, "-c", PROBE, str(REPO / "armopt")], capture_output=True, text=True, timeout=600, check=True)
    assert r.stdout.split() == [], f"kernels.warm_up leaves uncompiled: {r.stdout.split()}"
