"""Pure-Python/torch core of d3human. Never imports bpy (tested).

Every entry point (the CLI, batch workers, the add-on's operators, the tests) imports this
package before torch, which is why the one process-wide setting lives here: OpenMP threads
that spin while waiting make a CPU run many times slower when other processes share the
cores (measured on a loaded 2-core machine: 1.4-1.8 s per stage-1 step spinning, 0.18-0.23 s
passive). OpenMP reads it when torch loads its runtime; a user's own value wins.
"""

import os

os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
