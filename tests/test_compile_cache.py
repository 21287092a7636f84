"""pembjax.runtime's compile cache: where it lives, its pruning, and a CLI rerun that reads it and
gives the same numbers."""

import json
import os
import subprocess
import sys

from pembjax.runtime import compile_cache


def test_compile_cache_dir_from_the_environment(monkeypatch, tmp_path):
    for k in ("PEMBJAX_COMPILE_CACHE", "JAX_COMPILATION_CACHE_DIR", "XDG_CACHE_HOME"):
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    assert compile_cache.compile_cache_dir() == str(tmp_path / ".cache" / "pembjax" / "xla")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.compile_cache_dir() == str(tmp_path / "xdg" / "pembjax" / "xla")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jaxown"))
    assert compile_cache.compile_cache_dir() == str(tmp_path / "jaxown")  # the user's own JAX setting
    monkeypatch.setenv("PEMBJAX_COMPILE_CACHE", str(tmp_path / "mine"))
    assert compile_cache.compile_cache_dir() == str(tmp_path / "mine")  # pembjax's wins
    for off in ("off", "0", "no", "FALSE"):
        monkeypatch.setenv("PEMBJAX_COMPILE_CACHE", off)
        assert compile_cache.compile_cache_dir() is None
        assert compile_cache.enable_compile_cache() is None


def test_prune_removes_the_oldest_entries_first(tmp_path):
    for i in range(5):
        p = tmp_path / f"e{i}-cache"
        p.write_bytes(b"x" * 1000)
        os.utime(p, (1000 + i, 1000 + i))  # e0 the oldest
    assert compile_cache.prune_compile_cache(str(tmp_path), max_bytes=2500) == 3000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["e3-cache", "e4-cache"]
    assert compile_cache.prune_compile_cache(str(tmp_path), max_bytes=2500) == 0
    assert compile_cache.prune_compile_cache(str(tmp_path / "missing")) == 0


def _demo(env, out):
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "pembjax",
            "-q",
            "demo",
            "--n",
            "60",
            "--time",
            "0.05",
            "--chunk",
            "500",
            "--out",
            str(out),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_cli_rerun_reads_the_cache_and_gives_the_same_numbers(tmp_path):
    env = dict(os.environ, PEMBJAX_COMPILE_CACHE=str(tmp_path / "xla"))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    a = _demo(env, tmp_path / "a")
    entries = sorted(os.listdir(tmp_path / "xla"))
    assert entries, "the first run stored no compiled program"
    b = _demo(env, tmp_path / "b")
    assert sorted(os.listdir(tmp_path / "xla")) == entries  # the rerun compiled nothing new to store
    timing = {"wall_time_s", "compile_s", "stepping_time_s", "particle_steps_per_s", "files", "out", "png"}
    same = {k: v for k, v in a.items() if k not in timing}
    assert same and same == {k: v for k, v in b.items() if k not in timing}


def test_cli_without_the_cache_writes_none(tmp_path):
    env = dict(os.environ, PEMBJAX_COMPILE_CACHE="off", XDG_CACHE_HOME=str(tmp_path / "xdg"), HOME=str(tmp_path))
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    _demo(env, tmp_path / "a")
    assert not (tmp_path / "xdg" / "pembjax").exists() and not (tmp_path / ".cache" / "pembjax").exists()
