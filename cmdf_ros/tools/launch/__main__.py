"""Run cmdf-launch: ``python -m cmdf_ros.tools.launch``."""

import sys

from . import main

sys.exit(main())
