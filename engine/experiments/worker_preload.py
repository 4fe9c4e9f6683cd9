"""Modules a bench's worker processes need, imported once in the forkserver they are forked
from (``executor.dask_client``): each worker then starts with them loaded instead of importing
numpy, scipy, trimesh and the engine again, a second or more of CPU per worker paid while the
bench waits (docs/experiments.md). Imports only: nothing here runs a kernel or starts a thread,
so forking from the server stays safe."""

from __future__ import annotations

import numpy  # noqa: F401
import scipy.special  # noqa: F401
import scipy.spatial  # noqa: F401
import trimesh  # noqa: F401

import actsense.engine.experiments.trials  # noqa: F401
import actsense.engine.build.loader  # noqa: F401
import actsense.engine.run.compose  # noqa: F401
