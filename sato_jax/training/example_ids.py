"""Debug record of which examples each process fed (``train.record_example_ids: true``).

Every process appends to ``WORKDIR/example_ids/process_<i>.jsonl`` one line per train step,
``{"step": s, "ids": [...]}``: the source indices (the pipeline's ``example_id`` batch entry) of the
rows of its local batch, in batch order (packed batches: every filled slot, row by row). That proves the per-process data sharding of a multi-process
run (disjoint shards whose union is the training split). After a resume the re-run steps are appended
again (the last line of a step is the one that trained).
"""

from __future__ import annotations

import json
import os

import numpy as np

EXAMPLE_ID_KEY = "example_id"


class ExampleIdLog:
    """Appends this process's per-step example ids; ``write(step, batch)`` per step, ``close()`` at the end."""

    def __init__(self, workdir: str, process_index: int):
        directory = os.path.join(workdir, "example_ids")
        os.makedirs(directory, exist_ok=True)
        self.path = os.path.join(directory, f"process_{process_index}.jsonl")
        self._file = open(self.path, "a", encoding="utf-8")

    def write(self, step: int, batch: dict) -> None:
        if EXAMPLE_ID_KEY not in batch:
            raise KeyError(
                f"train.record_example_ids needs batches with an {EXAMPLE_ID_KEY!r} entry (as the Grain "
                f"pipeline's have); this batch has {sorted(batch)}"
            )
        ids = np.asarray(batch[EXAMPLE_ID_KEY]).reshape(-1)  # packed batches: [B, slots]
        ids = ids[ids >= 0].tolist()  # -1: an empty packed slot or an eval padding row
        self._file.write(json.dumps({"step": int(step), "ids": [int(i) for i in ids]}) + "\n")
        self._file.flush()

    def close(self) -> None:
        self._file.close()
