"""Whether the companion runs numba's compiled kernels (the selection's spheres and boxes, the EKF's
Kalman steps and model terms) or their numpy forms, which give the same numbers bit for bit.

``LQGO_NUMBA=0`` in the environment chooses numpy: a board where numba's LLVM does not fit (it
holds about 100 MB of a flying process's memory) or has no wheel. Where numba does not import
(none installed, or one built for another numpy), the numpy forms run whatever the setting.
"""

from __future__ import annotations

import importlib
import os
from types import ModuleType

NUMBA_ENV = "LQGO_NUMBA"  # "0": the numpy kernels even where numba imports


def compiled_wanted() -> bool:
    """Whether the environment asks for the compiled kernels (the default)."""
    return os.environ.get(NUMBA_ENV, "1") != "0"


def compiled_module(name: str) -> ModuleType | None:
    """The module of numba's kernels ``name`` (its import path, which imports numba), or None where
    they are not to run: not wanted (``LQGO_NUMBA=0``), or numba does not import."""
    if not compiled_wanted():
        return None
    try:
        return importlib.import_module(name)
    except ImportError:  # no numba, or one built for another numpy
        return None


def kernels(compiled: str, numpy: str) -> tuple[ModuleType, bool]:
    """The module of kernels to run, the ``compiled`` one (numba's) or the ``numpy`` one (named
    by their import paths), and whether it is the compiled one."""
    module = compiled_module(compiled)
    if module is not None:
        return module, True
    return importlib.import_module(numpy), False
