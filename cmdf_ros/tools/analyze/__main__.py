"""Run cmdf-analyze: ``python -m cmdf_ros.tools.analyze``."""

import sys

from .cli import main

sys.exit(main())
