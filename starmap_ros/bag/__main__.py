"""``python -m starmap_ros.bag``: the ``starmap-bag`` command line."""

import sys

from starmap_ros.bag.cli import main

sys.exit(main())
