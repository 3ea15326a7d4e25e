import sys

from command_center.node import main

sys.exit(main())
