import sys

from robot.node import main

sys.exit(main())
