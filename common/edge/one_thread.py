"""Imported first by every node's ``__main__``: one node, one process, one BLAS thread.

A node's linear algebra is small matrices (a symbol matrix of a few columns, a
fix's Jacobian); a multi-threaded BLAS only spins a second core for them: the
robot's 16-anchor epoch took the same wall time on twice the CPU.  It must run
before numpy is imported; a setting already in the environment wins.
"""

import os

for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")
