import sys

from anchors.node import main

sys.exit(main())
