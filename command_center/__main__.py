import common.edge.one_thread  # noqa: F401  (before numpy: one BLAS thread per node process)
import sys

from command_center.node import main

if __name__ == "__main__":      # also imported as __mp_main__ by spawned workers
    sys.exit(main())
