"""The on-disk compilation cache: a second process loads every program the
first compiled, with the same results to the bit; the command line keeps
one by default and none with --no-cache."""

import json
import os
import subprocess
import sys

import pytest

import pidjax
from pidjax.cache import cache_size, default_cache_directory

# A fresh process that evaluates one controller with the cache in argv[1]
# and prints the indices and its programs: compiled (or loaded) and loaded.
CHILD = r"""
import json, sys
import jax
jax.config.update("jax_enable_x64", True)
import pidjax
pidjax.enable_compilation_cache(sys.argv[1])
counts = {"programs": 0, "hits": 0}
def duration(event, seconds, **kwargs):
    if event == "/jax/core/compile/backend_compile_duration":
        counts["programs"] += 1
def event(name, **kwargs):
    if name == "/jax/compilation_cache/cache_hits":
        counts["hits"] += 1
jax.monitoring.register_event_duration_secs_listener(duration)
jax.monitoring.register_event_listener(event)
indices = pidjax.evaluate([1.2, 1.0, 0.3], pidjax.FOPDT(1.0, 1.0, 0.1))
print(json.dumps({"itae": float(indices.itae).hex(), "iae": float(indices.iae).hex(), **counts}))
"""


def _environment(**extra):
    """This process's environment without the test run's own cache."""
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_COMPILATION_CACHE", "PIDJAX_"))}
    return {**env, **extra}


def _child(cache):
    done = subprocess.run(
        [sys.executable, "-c", CHILD, str(cache)], env=_environment(), capture_output=True, text=True, check=True
    )
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_a_second_process_loads_every_program_from_the_cache(tmp_path):
    first = _child(tmp_path)
    programs, size = cache_size(tmp_path)
    assert first["hits"] == 0 and first["programs"] >= 1
    assert programs == first["programs"] and size > 0
    second = _child(tmp_path)
    assert second["hits"] == second["programs"] == first["programs"]
    assert (second["itae"], second["iae"]) == (first["itae"], first["iae"])
    assert cache_size(tmp_path) == (programs, size)


def _cli(*argv, env):
    return subprocess.run(
        [sys.executable, "-c", "import sys; from pidjax._cli import main; sys.exit(main())", *argv],
        env=env,
        capture_output=True,
        text=True,
        check=True,
    ).stdout


def test_the_command_line_keeps_a_cache_unless_told_not_to(tmp_path):
    argv = ("evaluate", "--delay", "0.1", "--gains", "1.2,1,0.3", "--json")
    off = tmp_path / "off"
    assert _cli("--no-cache", *argv, env=_environment(PIDJAX_CACHE_DIR=str(off)))
    assert cache_size(off) == (0, 0)
    assert "cache off" in _cli("cache", env=_environment(PIDJAX_CACHE_DIR=str(off), PIDJAX_NO_CACHE="1"))
    on = tmp_path / "on"
    first = _cli(*argv, env=_environment(PIDJAX_CACHE_DIR=str(on)))
    assert cache_size(on)[0] >= 1
    assert _cli(*argv, env=_environment(PIDJAX_CACHE_DIR=str(on))) == first
    status = _cli("cache", env=_environment(PIDJAX_CACHE_DIR=str(on)))
    assert str(on) in status and f"{cache_size(on)[0]} programs" in status
    (on / "notes.txt").write_text("not a program")
    _cli("cache", "--clear", env=_environment(PIDJAX_CACHE_DIR=str(on)))
    assert cache_size(on) == (0, 0) and (on / "notes.txt").exists()


def test_default_directory_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.delenv("PIDJAX_CACHE_DIR", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    assert default_cache_directory() == str(tmp_path / "pidjax" / "xla")
    monkeypatch.setenv("PIDJAX_CACHE_DIR", str(tmp_path / "mine"))
    assert default_cache_directory() == str(tmp_path / "mine")


@pytest.mark.parametrize("directory", ["", 3, ["a"]])
def test_a_bad_directory_is_refused(directory):
    with pytest.raises(ValueError, match="directory must be a folder path"):
        pidjax.enable_compilation_cache(directory)
