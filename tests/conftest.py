"""Imported before every test module: ``companion`` first, so that its BLAS setting holds before a
test module imports numpy (as the ``lqgo`` command has it)."""

import companion  # noqa: F401
