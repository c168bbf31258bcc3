"""The plain C loop of ``experiments/c/pid_loop.c``, built with the system's C compiler and called through ctypes.

The library is compiled at its first use into a temporary folder, with
``FLAGS`` (plain ``-O3``, no ``-march=native`` or ``-ffast-math``: the
portable build a C user would ship, with IEEE arithmetic as in pidjax) by
``$CC``, else the first of ``cc``, ``gcc`` and ``clang`` on the path. It runs
on the calling thread, one controller after another: one core.
"""

from __future__ import annotations

import ctypes
import os
import pathlib
import shutil
import subprocess
import tempfile

import numpy as np

SOURCE = pathlib.Path(__file__).resolve().parent / "c" / "pid_loop.c"
FLAGS = ("-O3", "-std=c99", "-fPIC", "-shared")
# The C function of each delay model; both take (n, gains, delay, dt, n_samples, substeps, indices).
FUNCTIONS = {"exact": "pid_dead_time", "dfr2": "pid_dfr2"}
INDEX_NAMES = ("mse", "iae", "ise", "itae", "itse")


def compiler() -> str | None:
    """The system's C compiler, or None where there is none."""
    candidates = [os.environ["CC"]] if os.environ.get("CC") else ["cc", "gcc", "clang"]
    for name in candidates:
        if shutil.which(name):
            return name
    return None


class CLoop:
    """The compiled library; ``indices`` evaluates a batch of controllers."""

    def __init__(self, cc: str):
        self.compiler = cc
        self.command = f"{cc} {' '.join(FLAGS)} {SOURCE.name} -o libpid_loop.so -lm"
        version = subprocess.run([cc, "--version"], capture_output=True, text=True)
        self.version = (version.stdout or version.stderr).splitlines()[0] if version.returncode == 0 else None
        # Kept for the object's life: the loaded library is read from it.
        self._folder = tempfile.TemporaryDirectory(prefix="pid_loop-")
        library = pathlib.Path(self._folder.name) / "libpid_loop.so"
        built = subprocess.run([cc, *FLAGS, str(SOURCE), "-o", str(library), "-lm"], capture_output=True, text=True)
        if built.returncode != 0:
            raise RuntimeError(f"{self.command} failed:\n{built.stderr}")
        self._library = ctypes.CDLL(str(library))
        array = np.ctypeslib.ndpointer(np.float64, flags="C_CONTIGUOUS")
        for name in FUNCTIONS.values():
            function = getattr(self._library, name)
            function.argtypes = [ctypes.c_long, array, ctypes.c_double, ctypes.c_double, ctypes.c_long]
            function.argtypes += [ctypes.c_long, array]
            function.restype = ctypes.c_int

    def indices(self, model: str, gains, delay: float, dt: float, n_samples: int, substeps: int) -> dict:
        """The five indices of ``(P, 3)`` gains (Kp, Ki, Kd) on one delay, ``(P,)`` each, in one call."""
        gains = np.ascontiguousarray(gains, np.float64).reshape(-1, 3)
        out = np.empty((len(gains), len(INDEX_NAMES)))
        status = getattr(self._library, FUNCTIONS[model])(len(gains), gains, delay, dt, n_samples, substeps, out)
        if status == -1:
            raise ValueError(f"delay {delay} is not a whole number of steps {dt} / {substeps}")
        if status != 0:
            raise MemoryError(f"{FUNCTIONS[model]} returned {status}")
        return dict(zip(INDEX_NAMES, out.T, strict=True))


def build() -> CLoop | None:
    """The compiled loop, or None where no C compiler is found."""
    cc = compiler()
    return None if cc is None else CLoop(cc)
