"""Checkpoints of a long sweep: each finished chunk of runs as one JSON file,
written atomically, so that a killed sweep resumes where it stopped."""

from __future__ import annotations

import hashlib
import json
import os
import pathlib
import tempfile

import numpy as np

from pidjax.models.controller import PIDOptions
from pidjax.optim.ga import GATrace
from pidjax.tuning.results import Tuning

MANIFEST = "manifest.json"
# 2: the GA trace has a median; 3: a general plant's realisation has a direct
# term; 4: a tuning records its controller's options.
FORMAT = 4
# Format 3's chunks read as tunings without their options.
READABLE = (3, 4)


def tuning_record(result) -> dict:
    """A :class:`pidjax.Tuning` as JSON-ready data (floats exactly, by repr)."""
    record = {}
    for name, value in vars(result).items():
        if name == "trace":
            value = {field: np.asarray(v, float).tolist() for field, v in value._asdict().items()}
        elif name == "options" and value is not None:
            value = value._asdict()
        elif isinstance(value, (tuple, np.ndarray)):
            value = [float(v) for v in value]
        record[name] = value
    return record


def tuning_from_record(record: dict):
    """The :class:`pidjax.Tuning` of :func:`tuning_record`."""
    values = dict(record)
    values["trace"] = GATrace(*(np.asarray(values["trace"][f], float) for f in GATrace._fields))
    # Tuning makes its gains an array.
    for name in ("lower", "upper"):
        if values[name] is not None:
            values[name] = tuple(values[name])
    options = values.get("options")
    if options is not None:
        limits = options["output_limits"]
        values["options"] = PIDOptions(**{**options, "output_limits": None if limits is None else tuple(limits)})
    return Tuning(**values)


def fingerprint(description: dict) -> str:
    """A digest of everything that fixes a sweep's results."""
    text = json.dumps(description, sort_keys=True, default=repr)
    return hashlib.sha256(text.encode()).hexdigest()


def _atomic_write(path: pathlib.Path, text: str) -> None:
    """Write ``text`` to ``path`` so that a reader sees all of it or nothing:
    a temporary file in the same folder, flushed to disk, then renamed."""
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(handle, "w") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        if os.path.exists(temporary):
            os.unlink(temporary)
        raise


class Checkpoint:
    """A folder of finished chunks of one sweep.

    ``manifest.json`` holds the sweep's fingerprint and its chunking; a
    folder holding another sweep's chunks raises ValueError rather than mix
    them. ``chunk_00003.json`` holds the :class:`pidjax.Tuning` records of
    chunk 3, in run order.
    """

    def __init__(self, folder, digest: str, chunks: int, runs: int):
        self.folder = pathlib.Path(folder)
        if self.folder.exists() and not self.folder.is_dir():
            raise ValueError(f"checkpoint must be a folder; {str(self.folder)!r} is a file")
        self.manifest = {"format": FORMAT, "fingerprint": digest, "chunks": chunks, "runs": runs}
        path = self.folder / MANIFEST
        found = json.loads(path.read_text()) if path.exists() else self.manifest
        if found.get("format") not in READABLE:
            raise ValueError(
                f"checkpoint {str(self.folder)!r} was written in checkpoint format {found.get('format')!r}, "
                f"this pidjax writes format {FORMAT}; give a new folder, or delete this one to start over"
            )
        if {**found, "format": FORMAT} != self.manifest:
            raise ValueError(
                f"checkpoint {str(self.folder)!r} holds another sweep (different settings, grid or chunk); "
                "give a new folder, or delete this one to start over"
            )

    def _path(self, index: int) -> pathlib.Path:
        return self.folder / f"chunk_{index:05d}.json"

    def load(self, index: int):
        """Chunk ``index``'s results, or None when it has not finished."""
        path = self._path(index)
        if not path.exists():
            return None
        return [tuning_from_record(r) for r in json.loads(path.read_text())]

    def save(self, index: int, results) -> None:
        # The folder and its manifest appear with the first finished chunk,
        # once the sweep's arguments have passed every check.
        path = self.folder / MANIFEST
        if not path.exists():
            self.folder.mkdir(parents=True, exist_ok=True)
            _atomic_write(path, json.dumps(self.manifest, indent=2))
        _atomic_write(self._path(index), json.dumps([tuning_record(r) for r in results]))
