"""Whether the companion runs numba's compiled kernels (the selection's spheres, the EKF's Kalman
steps) or their numpy forms, which give the same numbers.

``LQGO_NUMBA=0`` in the environment chooses numpy: a board where numba's LLVM does not fit (it
holds about 100 MB of a flying process's memory) or has no wheel. Where numba does not import
(none installed, or one built for another numpy), the numpy forms run whatever the setting.
"""

from __future__ import annotations

import os

NUMBA_ENV = "LQGO_NUMBA"  # "0": the numpy kernels even where numba imports


def compiled_wanted() -> bool:
    """Whether the environment asks for the compiled kernels (the default)."""
    return os.environ.get(NUMBA_ENV, "1") != "0"
