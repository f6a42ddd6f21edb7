"""The boxes' narrow phase (the selection's still boxes, Eq. 22 against faces inflated by the
prediction's uncertainty): numba's compiled kernel (:mod:`companion.lqg.boxes_compiled`) where numba
imports, else the same arithmetic as numpy array operations (:mod:`companion.lqg.boxes_numpy`),
with the same intervals bit for bit (tests/test_boxes.py). ``LQGO_NUMBA=0`` chooses numpy
(:mod:`companion.compiled`). The controller imports this module when it is built, so that no cycle
pays for it."""

from __future__ import annotations

from companion.compiled import kernels

_kernels, COMPILED = kernels("companion.lqg.boxes_compiled", "companion.lqg.boxes_numpy")
box_intervals = _kernels.box_intervals

__all__ = ["COMPILED", "box_intervals"]
