"""A sweep shared by the processes of a ``jax.distributed`` job: each takes
every P-th chunk, and all of them end with the whole table."""

from __future__ import annotations

import json

import jax
import numpy as np

from ._checkpoint import tuning_from_record, tuning_record


def share(distributed: bool) -> tuple[int, int]:
    """``(processes, this one)`` among which a sweep's chunks are dealt."""
    if not isinstance(distributed, (bool, np.bool_)):
        raise ValueError(f"distributed must be True or False; got {distributed!r}")
    if not distributed:
        return 1, 0
    return jax.process_count(), jax.process_index()


def _allgather(values: np.ndarray) -> np.ndarray:
    """``values`` of every process, stacked in process order."""
    from jax.experimental import multihost_utils

    return np.asarray(multihost_utils.process_allgather(values))


def check_same_sweep(digest: str) -> None:
    """Raise ValueError, in every process, unless every process describes the
    same sweep (the fingerprint of its arguments and grid): processes that
    each ran their own sweep would otherwise deal out chunks of different
    grids and stitch a table of neither."""
    digests = _allgather(np.frombuffer(bytes.fromhex(digest), np.uint8))
    differ = [p for p, row in enumerate(digests) if bytes(row).hex() != digest]
    if differ:
        raise ValueError(
            "sweep: every process of a jax.distributed job must call sweep with the same arguments "
            f"(processes {differ} differ from process {jax.process_index()}); "
            "pass distributed=False to run a separate sweep in each process"
        )


def gather_chunks(finished: dict) -> dict:
    """Every process's finished chunks (``{chunk index: [Tuning]}``), merged,
    in every process: each process's chunks travel as the JSON records of the
    checkpoints (floats exactly), padded to the longest."""
    text = json.dumps({str(k): [tuning_record(r) for r in v] for k, v in finished.items()})
    payload = np.frombuffer(text.encode(), np.uint8)
    sizes = _allgather(np.array([payload.size], np.int32)).reshape(-1)
    padded = np.zeros(int(sizes.max()), np.uint8)
    padded[: payload.size] = payload
    rows = _allgather(padded)
    merged = {}
    for row, size in zip(rows, sizes, strict=True):
        for k, records in json.loads(bytes(row[:size]).decode()).items():
            merged[int(k)] = [tuning_from_record(r) for r in records]
    return merged
