"""A sweep shared by the processes of a ``jax.distributed`` job: each takes
every P-th chunk, and all of them end with the whole table."""

from __future__ import annotations

import json

import jax
import numpy as np

from pidjax.scale.checkpoint import tuning_from_record, tuning_record

# The most bytes one collective moves per process: a large sweep's records
# travel in slices, not as one replicated buffer.
SLICE_BYTES = 64 * 2**20


def share(distributed: bool) -> tuple[int, int]:
    """``(processes, this one)`` among which a sweep's chunks are dealt."""
    if not isinstance(distributed, (bool, np.bool_)):
        raise ValueError(f"distributed must be True or False; got {distributed!r}")
    if not distributed:
        return 1, 0
    return jax.process_count(), jax.process_index()


def _allgather(values: np.ndarray) -> np.ndarray:
    """``values`` of every process, stacked in process order (int64 kept)."""
    from jax.experimental import multihost_utils

    with jax.enable_x64(True):
        return np.asarray(multihost_utils.process_allgather(values))


def _raise_if_any_failed(failure: BaseException | None) -> None:
    """Every process learns whether any failed, so that none waits forever
    in a later collective: the failed ones raise their own error, the others
    a RuntimeError naming them."""
    failed = [p for p, flag in enumerate(_allgather(np.array([failure is not None], np.uint8)).reshape(-1)) if flag]
    if failure is not None:
        raise failure
    if failed:
        raise RuntimeError(f"sweep: processes {failed} of the jax.distributed job failed; see their errors")


def check_same_sweep(digest: str, failure: BaseException | None = None) -> None:
    """Raise, in every process, unless every process describes the same
    sweep (the fingerprint of its arguments and grid) and none has failed
    its own checks (``failure``): processes that each ran their own sweep
    would otherwise deal out chunks of different grids and stitch a table of
    neither."""
    _raise_if_any_failed(failure)
    digests = _allgather(np.frombuffer(bytes.fromhex(digest), np.uint8))
    differ = [p for p, row in enumerate(digests) if bytes(row).hex() != digest]
    if differ:
        raise ValueError(
            "sweep: every process of a jax.distributed job must call sweep with the same arguments "
            f"(processes {differ} differ from process {jax.process_index()}); "
            "pass distributed=False to run a separate sweep in each process"
        )


def gather_chunks(finished: dict, failure: BaseException | None = None) -> dict:
    """Every process's finished chunks (``{chunk index: [Tuning]}``), merged,
    in every process, once none has failed (``failure``: this one's error):
    each process's chunks travel as the JSON records of the checkpoints
    (floats exactly), in slices of at most :data:`SLICE_BYTES`."""
    _raise_if_any_failed(failure)
    text = json.dumps({str(k): [tuning_record(r) for r in v] for k, v in finished.items()})
    payload = np.frombuffer(text.encode(), np.uint8)
    sizes = _allgather(np.array([payload.size], np.int64)).reshape(-1)
    rows = [bytearray() for _ in sizes]
    top = int(sizes.max())
    for offset in range(0, top, SLICE_BYTES):
        piece = np.zeros(min(SLICE_BYTES, top - offset), np.uint8)
        mine = payload[offset : offset + piece.size]
        piece[: mine.size] = mine
        for row, part in zip(rows, _allgather(piece), strict=True):
            row.extend(part.tobytes())
    merged = {}
    for row, size in zip(rows, sizes, strict=True):
        for k, records in json.loads(bytes(row[:size]).decode()).items():
            merged[int(k)] = [tuning_from_record(r) for r in records]
    return merged
