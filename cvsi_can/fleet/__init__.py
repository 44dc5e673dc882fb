"""``cvsi-can fleet``: many logs replayed as Dask tasks into Parquet datasets (docs/fleet.md).

* :mod:`.inputs` — INPUT files/directories/globs and the manifest;
* :mod:`.matching` — which shipped profile a log needs, by its CAN IDs;
* :mod:`.task` — one log: replay, episodes, rows, atomic writes (what a worker runs);
* :mod:`.episodes` — the ticks as columns, an episode's ``events`` row (episodes: cvsi_can.events);
* :mod:`.schema` — the datasets' columns and schema version;
* :mod:`.dataset` — the output directory: atomic files, resume, reading back;
* :mod:`.job` — the Dask job (local cluster or ``--scheduler``), progress;
* :mod:`.report` — the per-vehicle table and plots (``cvsi-can fleet-report``).
"""
