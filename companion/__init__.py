"""lqgo's companion computer: the LQG-Obstacle core, the daemon, and its tools."""

import os

# The control cycle multiplies many small matrices; BLAS threads only add contention on a 2-core
# companion computer that also runs the simulator. Set here, before this package imports numpy;
# a process it starts (the prewarm worker) inherits it, and builds its models bit for bit as
# this one does (BLAS results can differ in the last bits with the thread count).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
