"""Settings of the test session."""

import os

from estimators.kernels.cache import BACKGROUND_ENV
from estimators.kernels import AVAILABLE

# `run` and `estimate` (--backend auto) start no background compile of kernels that are not cached: the tests that
# test it set the variable themselves
os.environ[BACKGROUND_ENV] = "0"

if AVAILABLE:
    # A process keeps the kernel cache folder of its first kernel. Tests that point VEHICLE_ESTIMATION_CACHE at a
    # temporary folder (for their highway-env recordings) would otherwise send the kernels of their worker process
    # there too, and compile them again; the folder is fixed here, before any test runs.
    from estimators.kernels.cache import _folder

    _folder()
