"""The spheres' narrow phase (the selection's moving and still spheres, Eq. 22 against an inflated
radius): numba's compiled kernels (:mod:`companion.lqg.spheres_compiled`) where numba imports, else
the same arithmetic as numpy array operations (:mod:`companion.lqg.spheres_numpy`), which select
the same targets (tests/test_spheres.py) at a higher cost per neighbour (docs/benchmarks.md).

``LQGO_NUMBA=0`` in the environment chooses numpy (:mod:`companion.compiled`). The selector imports
this module at its first sphere; the controller when it is built, so that no cycle pays for it.
"""

from __future__ import annotations

from companion.compiled import NUMBA_ENV, kernels

_kernels, COMPILED = kernels("companion.lqg.spheres_compiled", "companion.lqg.spheres_numpy")
inflated_radii = _kernels.inflated_radii
moving_sphere_intervals = _kernels.moving_sphere_intervals
sphere_intervals = _kernels.sphere_intervals

__all__ = ["COMPILED", "NUMBA_ENV", "inflated_radii", "moving_sphere_intervals", "sphere_intervals"]
