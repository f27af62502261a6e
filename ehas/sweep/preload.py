"""Dask worker preload of the local sweep cluster (``LocalCluster(preload=[...])``).

Each worker imports the task code and the heavy libraries every run needs as it starts,
while the client still reads the store and orders the tasks, instead of when its first
task arrives (about 2 s of imports a worker, scipy.signal alone about 1 s).
"""

from __future__ import annotations

import scipy.signal  # noqa: F401  every run's ride metrics (the ISO 2631 weighting)

import ehas.sweep.engine  # noqa: F401  the task code: ehas.studies and the designs

__all__: list[str] = []
