"""``python -m estimators.apps.cli ...`` is ``vehicle-estimation ...``."""

import sys

from . import main

sys.exit(main())
