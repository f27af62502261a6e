"""Design-space exploration: Monte Carlo robustness and Pareto fronts on Dask.

- :mod:`ehas.sweep.space`: the parameter box and its sampling (scipy.stats.qmc);
- :mod:`ehas.sweep.tuning`: the tuning knobs of each controller family;
- :mod:`ehas.sweep.task`: one task (one closed-loop run), its key and its record;
- :mod:`ehas.sweep.store`: the Parquet record store (incremental, kill-safe);
- :mod:`ehas.sweep.engine`: Dask execution, resume and fault handling;
- :mod:`ehas.sweep.forkserver`, :mod:`ehas.sweep.preload`: how the local workers start
  (forked from one process that imported the task code once);
- :mod:`ehas.sweep.samples`: the samples stored beside the records (a rerun reads them);
- :mod:`ehas.sweep.resume`: the code version, an invocation's fingerprint and its
  completion marker (what a command knows before it imports the workbench);
- :mod:`ehas.sweep.montecarlo`, :mod:`ehas.sweep.pareto`: the two studies and reports;
- :mod:`ehas.sweep.config`: their configuration; :mod:`ehas.sweep.cli`: the commands.

User guide: ``docs/howto/design-space.md``.
"""

from __future__ import annotations

__all__: list[str] = []
