"""Repository-wide pytest set-up."""

import os

# Before torch loads OpenMP: spinning OpenMP threads make small torch ops 7-8x slower on a
# machine shared with other processes (see docs/reconstruction.md, CPU performance).
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
