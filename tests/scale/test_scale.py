"""Large sweeps: chunks of runs, checkpoints that survive a killed process."""

import dataclasses
import json
import os
import signal
import socket
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import pidjax
from pidjax.scale.checkpoint import FORMAT

SMALL = {"loop": pidjax.Loop(delay_model=pidjax.DFR2()), "search": pidjax.GA(population=8, generations=4)}
GRID = ([0.1, 0.2, 0.3], ["IAE", "ITAE"], 2)
# The settings objects' reprs, which the child scripts below evaluate.
SETTINGS_IMPORT = "from pidjax import DFR2, GA, Exact, Loop, Pade"

CHILD = """
import os, pathlib, signal, sys
import jax
jax.config.update("jax_enable_x64", True)
import pidjax
{imports}

folder = pathlib.Path(sys.argv[1])


def progress(stage, done, total):
    # Killed outright (no cleanup) once the first chunk is on disk, in the
    # middle of the second chunk's GA.
    if (folder / "chunk_00000.json").exists() and done >= 2:
        os.kill(os.getpid(), signal.SIGKILL)


pidjax.sweep({grid}, chunk=2, checkpoint=folder, progress=progress, **{small})
"""


def test_killed_sweep_resumes_with_identical_results(tmp_path):
    """A sweep of 12 runs in chunks of 2, killed with SIGKILL during its
    second chunk, leaves the first chunk (and no partial file); run again with the same arguments it loads
    that chunk, runs the rest, and its table equals an uninterrupted sweep's.
    The first chunk ran with a progress callable, the uninterrupted sweep
    without: the same programs, the same bits."""
    folder = tmp_path / "checkpoint"
    script = textwrap.dedent(CHILD).format(grid=repr(GRID)[1:-1], small=repr(SMALL), imports=SETTINGS_IMPORT)
    child = subprocess.run([sys.executable, "-c", script, str(folder)], capture_output=True, text=True, timeout=600)
    assert child.returncode == -signal.SIGKILL, child.stderr
    assert sorted(os.listdir(folder)) == ["chunk_00000.json", "manifest.json"]
    resumed = pidjax.sweep(*GRID, chunk=2, checkpoint=folder, **SMALL)
    assert sorted(os.listdir(folder)) == [f"chunk_{k:05d}.json" for k in range(6)] + ["manifest.json"]
    uninterrupted = pidjax.sweep(*GRID, chunk=2, **SMALL)
    assert resumed.to_csv() == uninterrupted.to_csv()
    again = pidjax.sweep(*GRID, chunk=2, checkpoint=folder, **SMALL)
    assert again.to_csv() == uninterrupted.to_csv()
    assert [r.trace.mean.tolist() for r in again.results] == [r.trace.mean.tolist() for r in uninterrupted.results]


def _search(**changes):
    """SMALL with its GA changed (checked as it is made)."""
    return {**SMALL, "search": dataclasses.replace(SMALL["search"], **changes)}


def test_checkpoint_of_another_sweep_and_bad_chunks(tmp_path):
    """A folder holding another sweep's chunks, or an older checkpoint
    format's, a file as the folder and a bad chunk raise ValueError before
    anything runs."""
    folder = tmp_path / "checkpoint"
    pidjax.sweep([0.1], ["IAE"], 1, chunk=1, checkpoint=folder, **SMALL)
    with pytest.raises(ValueError, match="holds another sweep"):
        pidjax.sweep([0.2], ["IAE"], 1, chunk=1, checkpoint=folder, **SMALL)
    with pytest.raises(ValueError, match="holds another sweep"):
        pidjax.sweep([0.1], ["IAE"], 1, chunk=1, checkpoint=folder, **_search(generations=5))
    manifest = folder / "manifest.json"
    # Format 3, before a tuning recorded its options: its chunks still read.
    first = pidjax.sweep([0.1], ["IAE"], 1, chunk=1, checkpoint=folder, **SMALL)
    for path in folder.glob("chunk_*.json"):
        records = json.loads(path.read_text())
        path.write_text(json.dumps([{k: v for k, v in r.items() if k != "options"} for r in records]))
    manifest.write_text(manifest.read_text().replace(f'"format": {FORMAT}', '"format": 3'))
    resumed = pidjax.sweep([0.1], ["IAE"], 1, chunk=1, checkpoint=folder, **SMALL)
    assert resumed.results[0].options is None and first.results[0].options is not None
    assert np.array_equal(resumed.results[0].gains, first.results[0].gains)
    manifest.write_text(manifest.read_text().replace('"format": 3', '"format": 1'))
    with pytest.raises(ValueError, match=f"written in checkpoint format 1, this pidjax writes format {FORMAT}"):
        pidjax.sweep([0.1], ["IAE"], 1, chunk=1, checkpoint=folder, **SMALL)
    (tmp_path / "file").write_text("")
    with pytest.raises(ValueError, match="checkpoint must be a folder"):
        pidjax.sweep([0.1], ["IAE"], 1, checkpoint=tmp_path / "file", **SMALL)
    with pytest.raises(ValueError, match="checkpoint must be None or a folder path"):
        pidjax.sweep([0.1], ["IAE"], 1, checkpoint=3, **SMALL)
    for chunk in (0, 2.5, True):
        with pytest.raises(ValueError, match="chunk must be an integer >= 1"):
            pidjax.sweep([0.1], ["IAE"], 1, chunk=chunk, **SMALL)
    # Refused before the folder is made.
    with pytest.raises(ValueError, match="index"):
        pidjax.sweep([0.1], ["XYZ"], 1, checkpoint=tmp_path / "fresh", **SMALL)
    with pytest.raises(ValueError, match="one per delay"):
        pidjax.sweep([0.1], ["IAE"], 1, checkpoint=tmp_path / "fresh", **_search(bounds=[[[0.1] * 3, [1.0] * 3]] * 2))
    assert not (tmp_path / "fresh").exists()


DEVICES = """
import dataclasses
import os
import jax
jax.config.update("jax_enable_x64", True)
import numpy as np
import pidjax
{imports}

assert len(jax.devices()) == 4, jax.devices()
small = {small}
# Delays of one integration grid for the rational model (see
# internal.rational_phases): every chunk of 3 runs one compiled program, where
# delays from 0.1 to 1 s had compiled one program per chunk.
delays = [0.7, 0.8, 0.9, 1.0, 1.1]
for model in {models}:
    settings = {{**small, "loop": dataclasses.replace(small["loop"], delay_model=model)}}
    # 10 runs in chunks of 3: four chunks, the last repeating its last run,
    # one per device, at once.
    four = pidjax.sweep(delays, ["IAE"], 2, chunk=3, **settings)
    for count in (1, 2):
        fewer = pidjax.sweep(delays, ["IAE"], 2, chunk=3, devices=count, **settings)
        assert four.to_csv() == fewer.to_csv(), (model, count)
        assert all(np.array_equal(a.trace.best, b.trace.best) for a, b in zip(four.results, fewer.results))
    # Begun on four devices, two of its chunks lost, resumed on one.
    folder = {folder!r} + "/" + model.name
    pidjax.sweep(delays, ["IAE"], 2, chunk=3, checkpoint=folder, **settings)
    for lost in (1, 3):
        os.remove(f"{{folder}}/chunk_{{lost:05d}}.json")
    resumed = pidjax.sweep(delays, ["IAE"], 2, chunk=3, checkpoint=folder, devices=1, **settings)
    assert resumed.to_csv() == four.to_csv(), model
    one = pidjax.sweep(delays, ["IAE"], 2, devices=1, **settings)
    assert all(np.array_equal(a.gains, b.gains) for a, b in zip(four.results, one.results, strict=True)), model
    np.testing.assert_allclose([r.value for r in four.results], [r.value for r in one.results], rtol=1e-12)
print("identical")
"""


def _flags(devices):
    """This process's XLA flags, with the host platform split in ``devices``."""
    return f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={devices}".strip()


def _four_devices(models, folder):
    env = {**os.environ, "XLA_FLAGS": _flags(4), "JAX_PLATFORMS": "cpu"}
    script = textwrap.dedent(DEVICES).format(
        small=repr(SMALL), models=repr(models), folder=str(folder), imports=SETTINGS_IMPORT
    )
    child = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=900, env=env)
    assert child.returncode == 0, child.stderr[-3000:]
    assert child.stdout.strip().endswith("identical")


def test_sweep_over_four_devices_matches_one(tmp_path):
    """Four CPU devices (XLA's host platform split, in a subprocess): a
    sweep in chunks of 3 runs spread over them gives, bit for bit, the table
    of one and of two devices, and of one device resuming its checkpoint
    after two of its four chunks were lost;
    against one device in a single chunk the gains are the same and the
    indices agree to 1e-12 (a batch of another size rounds its sums
    differently). The rational model."""
    _four_devices((pidjax.DFR2(),), tmp_path)


@pytest.mark.slow
def test_sweep_over_four_devices_matches_one_with_the_exact_delay(tmp_path):
    """As above with the true dead time, whose kernel compiles for each
    chunk's own delays."""
    _four_devices((pidjax.Exact(),), tmp_path)


HOST = """
import dataclasses
import sys
import jax
jax.config.update("jax_enable_x64", True)
port, process, folder, out = sys.argv[1:]
jax.distributed.initialize(f"127.0.0.1:{{port}}", num_processes=2, process_id=int(process))
import pidjax
{imports}

assert jax.process_count() == 2 and len(jax.local_devices()) == 2
small = {{**{small}, "distributed": True}}
try:
    # Process 1 asks for another sweep: both refuse, neither hangs.
    other = dataclasses.replace(small["search"], generations=4 + int(process))
    pidjax.sweep({grid}, chunk=2, **{{**small, "search": other}})
except ValueError as error:
    print("refused:", error)
try:
    # One chunk, process 0's, which fails: process 1 (with nothing to run)
    # hears of it rather than wait. The automatic box fails inside the
    # chunk, on the plant of delay 0 (it has no phase crossover), where the
    # checks that every process makes up front cannot see it.
    pidjax.sweep([0.0], ["IAE"], 1, **small)
except (ValueError, RuntimeError) as error:
    print("failed:", type(error).__name__, error)
table = pidjax.sweep({grid}, chunk=2, checkpoint=folder, **small)
with open(out, "w") as stream:
    stream.write(table.to_csv())
jax.distributed.shutdown()
"""


def _free_port():
    with socket.socket() as probe:
        probe.bind(("127.0.0.1", 0))
        return probe.getsockname()[1]


def test_sweep_shared_by_two_processes(tmp_path):
    """Two processes of a ``jax.distributed`` job on loopback, two CPU
    devices each, share a sweep of 12 runs in 6 chunks (process 0 the even
    chunks, process 1 the odd) with one checkpoint folder: each returns the
    whole table, equal to one process's, and the folder holds every chunk.
    A sweep with different arguments in the two raises ValueError in both;
    a failure in one process raises in both."""
    env = {**os.environ, "XLA_FLAGS": _flags(2), "JAX_PLATFORMS": "cpu"}
    script = textwrap.dedent(HOST).format(small=repr(SMALL), grid=repr(GRID)[1:-1], imports=SETTINGS_IMPORT)
    port, folder = str(_free_port()), str(tmp_path / "checkpoint")
    outs = [tmp_path / f"table{p}.csv" for p in range(2)]
    logs = [(tmp_path / f"stdout{p}", tmp_path / f"stderr{p}") for p in range(2)]
    children = []
    try:
        for p in range(2):
            with open(logs[p][0], "w") as stdout, open(logs[p][1], "w") as stderr:
                command = [sys.executable, "-c", script, port, str(p), folder, str(outs[p])]
                children.append(subprocess.Popen(command, stdout=stdout, stderr=stderr, env=env))
        for child, (stdout, stderr) in zip(children, logs, strict=True):
            assert child.wait(timeout=600) == 0, stderr.read_text()[-3000:]
            printed = stdout.read_text()
            assert "refused: sweep: every process of a jax.distributed job" in printed
        assert "failed: ValueError bounds='auto' derives the box" in logs[0][0].read_text()
        assert "failed: RuntimeError sweep: processes [0] of the jax.distributed job failed" in logs[1][0].read_text()
    finally:
        for child in children:
            child.kill()
    alone = pidjax.sweep(*GRID, chunk=2, **SMALL).to_csv()
    assert [out.read_text() for out in outs] == [alone, alone]
    assert sorted(os.listdir(folder)) == [f"chunk_{k:05d}.json" for k in range(6)] + ["manifest.json"]


def test_bad_devices():
    for devices in (0, 99, "cpu", [], [1, 2]):
        with pytest.raises(ValueError, match="devices must be"):
            pidjax.sweep([0.1], ["IAE"], 1, devices=devices, **SMALL)
    for distributed in (None, "yes", 1):
        with pytest.raises(ValueError, match="distributed must be True or False"):
            pidjax.sweep([0.1], ["IAE"], 1, distributed=distributed, **SMALL)
