"""What a local sweep worker imports before its first task: the task code.

It is the preload of the server the workers are forked from
(:mod:`ehas.sweep.forkserver`), imported there once for every worker, and the Dask worker
preload of the local cluster (``LocalCluster(preload=[...])``), which imports it in a
worker that does not have it yet (a spawned worker, one restarted after a death): about
2 s of imports, scipy.signal alone about 1 s, done as the worker starts instead of when
its first task arrives.
"""

from __future__ import annotations

import scipy.signal  # noqa: F401  every run's ride metrics (the ISO 2631 weighting)

import ehas.sweep.engine  # noqa: F401  the task code: ehas.studies and the designs

__all__: list[str] = []
