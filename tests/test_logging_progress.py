"""Logging and progress: the ``pembjax`` logger, the bar with rate / ETA / compile time, ``-q`` / ``-v``,
and ``--dump-every`` on a tiny ``pembjax demo`` (50 disks, a few hundred steps)."""

import contextlib
import io
import json
import logging
import os
import subprocess
import sys
import xml.etree.ElementTree as ET

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from pembjax import cli, dem, progress
from pembjax.runtime import compile_timer, interrupt
from pembjax.peers.lammps import read_dump

TINY = ["--n", "50", "--width", "0.05", "--time", "0.0063", "--chunk", "100"]  # 300 steps of 2.1e-5 s


@pytest.fixture(autouse=True)
def _reset_logging():
    """cli.main configures the pembjax logger (level, stderr handler): undo it after each test."""
    yield
    lg = logging.getLogger("pembjax")
    for h in list(lg.handlers):
        if isinstance(h, cli._StderrHandler):
            lg.removeHandler(h)
    lg.setLevel(logging.NOTSET)


def _cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = cli.main(argv)
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    rc, stdout, stderr = _cli(["demo", *TINY, "--out", str(out), "--dump-every", "100", "--dump-format", "vtk,lammps"])
    return rc, stdout, stderr, out


def test_demo_shows_progress_with_rate_eta_and_compile_time(demo_run):
    rc, stdout, stderr, _ = demo_run
    assert rc == 0
    assert "steps/s" in stderr and "particle-steps/s" in stderr and "eta" in stderr
    assert "compiled in" in stderr
    assert "[demo] 300 steps in" in stderr  # the closing line of the run
    assert "steps/s" not in stdout  # stdout keeps the user's summary only
    json.loads(stdout[stdout.index("{") :])


def test_demo_dump_every_writes_frames_for_paraview_and_ovito(demo_run):
    rc, stdout, _, out = demo_run
    summary = json.loads((out / "demo_summary.json").read_text())
    frames = out / "frames"
    assert summary["frames"]["count"] == 4 and summary["frames"]["steps"] == [0, 300]
    steps = [0, 100, 200, 300]
    for name in ("particles", "walls", "contacts"):
        col = ET.parse(frames / f"{name}.pvd").getroot().find("Collection")
        assert [ds.get("file") for ds in col] == [f"{name}_{k:010d}.vtp" for k in steps]
        assert all((frames / ds.get("file")).exists() for ds in col)
    last = read_dump(str(frames / "particles_0000000300.lammpstrj"))
    assert last[0][0] == 300 and len(last[0][1]["x"]) == 50
    assert np.all(np.isfinite(last[0][1]["vy"]))
    # the last frame is the run's final state: its packing height is the summary's
    top = float(np.max(last[0][1]["y"] + last[0][1]["radius"]))
    assert top == summary["packing_height_m"]


def test_quiet_silences_progress(tmp_path):
    rc, stdout, stderr = _cli(["-q", "demo", *TINY, "--out", str(tmp_path)])
    assert rc == 0
    assert "[demo]" not in stderr and "steps/s" not in stderr and "%|" not in stderr
    assert json.loads(stdout[stdout.index("{") :])["steps"] == 300


def test_verbose_names_the_loggers(tmp_path):
    rc, _, stderr = _cli(["-v", "demo", *TINY, "--out", str(tmp_path)])
    assert rc == 0
    assert "INFO pembjax.progress: [demo] 300 steps in" in stderr
    assert logging.getLogger("pembjax").level == logging.DEBUG


@pytest.mark.parametrize(
    "argv, option",
    [
        (["--dump-every", "0"], "--dump-every"),
        (["--dump-every", "1.5"], "--dump-every"),
        (["--dump-every", "nan"], "--dump-every"),
        (["--dump-every", "10", "--dump-format", "vtu"], "--dump-format"),
        (["--dump-format", "lammps"], "--dump-format"),
    ],
)
@pytest.mark.parametrize("command", ["demo", "biaxial", "trapdoor"])
def test_bad_dump_options_one_line_exit_2(command, argv, option, tmp_path):
    out = tmp_path / "o"
    rc, stdout, stderr = _cli([command, "--out", str(out), *argv])
    assert rc == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"pembjax {command}: error: {option}")
    assert not out.exists()


# ------------------------------------------------------------------ library side


def _tiny():
    from pembjax.scenes.pour import pour_scene

    return pour_scene(50, 0.05, seed=0)


def test_run_progress_logs_to_the_pembjax_logger(caplog, monkeypatch):
    """Without tqdm: one INFO line per chunk (rate, ETA, compile time) and a closing line."""
    monkeypatch.setattr(progress, "_tqdm", lambda: None)
    cfg, st, pr = _tiny()
    with caplog.at_level(logging.INFO, logger="pembjax"):
        dem.run(cfg, st, pr, 300, chunk=100, progress=True, label="tiny")
    recs = [r for r in caplog.records if r.name == "pembjax.progress"]
    lines = [r.getMessage() for r in recs]
    assert len(lines) == 4, lines
    for k, line in enumerate(lines[:3]):
        assert line.startswith(f"[tiny] step {100 * (k + 1)}/300")
        assert "steps/s" in line and "particle-steps/s" in line and "eta" in line and "compiled in" in line
    assert lines[3].startswith("[tiny] 300 steps in") and "particle-steps/s" in lines[3]


def test_run_progress_bar_with_tqdm(monkeypatch, caplog):
    pytest.importorskip("tqdm")
    caplog.set_level(logging.INFO, logger="pembjax")
    cfg, st, pr = _tiny()
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    dem.run(cfg, st, pr, 200, chunk=100, progress=True, label="bar")
    text = err.getvalue()
    assert "[bar]" in text and "100%" in text and "200/200" in text and "eta" in text


def test_logging_above_info_hides_the_bar(monkeypatch, caplog):
    cfg, st, pr = _tiny()
    err = io.StringIO()
    monkeypatch.setattr(sys, "stderr", err)
    with caplog.at_level(logging.WARNING, logger="pembjax"):
        dem.run(cfg, st, pr, 200, chunk=100, progress=True, label="hidden")
    assert err.getvalue() == ""
    assert not [r for r in caplog.records if r.name.startswith("pembjax")]


def test_compile_timer_counts_compilation_only():
    t = compile_timer.CompileTimer()
    if not t.available:
        pytest.skip("this JAX has no compile time-span events")
    f = jax.jit(lambda x: jnp.sin(x) * 3.0 + jnp.cos(x) ** 2)
    f(jnp.arange(7.0)).block_until_ready()
    assert t.seconds > 0.0
    t2 = compile_timer.CompileTimer()
    f(jnp.arange(7.0)).block_until_ready()  # cached: nothing compiled
    assert t2.seconds == 0.0


def test_library_configures_no_logging_at_import():
    code = (
        "import logging, pembjax, pembjax.dem, pembjax.output, pembjax.progress, pembjax.scenes.trapdoor, "
        "pembjax.scenes.biaxial, pembjax.scenes.reproduce, pembjax.samples, pembjax.cli; "
        "print(len(logging.getLogger().handlers), len(logging.getLogger('pembjax').handlers), "
        "logging.getLogger('pembjax').level)"
    )
    r = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)},
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["0", "0", "0"]


def test_a_recorded_ctrl_c_stops_a_run_at_its_next_chunk(monkeypatch):
    """A Ctrl-C that the CLI recorded (pembjax.runtime.interrupt.note_interrupt) but whose KeyboardInterrupt
    was swallowed (inside JAX's compilation) stops the run at the next chunk; nothing happens without one."""
    cfg, st, pr = _tiny()
    dem.run(cfg, st, pr, 200, chunk=100, progress=True, label="tiny")  # no interrupt recorded
    monkeypatch.setattr(interrupt, "_pending", False)
    calls = []
    real = dem.run

    def swallowed(*a, **k):  # what a swallowed KeyboardInterrupt leaves behind: only the record
        calls.append(1)
        interrupt.note_interrupt()
        return real(*a, **k)

    with pytest.raises(KeyboardInterrupt):
        swallowed(cfg, st, pr, 300, chunk=100, progress=True, label="tiny")
    assert calls == [1] and interrupt.interrupt_pending()


def test_task_progress_log_lines_count_tasks_and_exclude_compile_from_the_rate(monkeypatch, caplog):
    """Without tqdm: one line per finished task with done/total, the ETA and the workers' stepping
    rate (compile seconds taken out); a closing line with the totals."""
    caplog.set_level(logging.INFO, logger="pembjax")
    lines, now = [], [0.0]
    monkeypatch.setattr(progress.time, "perf_counter", lambda: now[0])
    p = progress.TaskProgress("eval 1", 4, workers=2, log=lines.append, use_tqdm=False)
    assert not p.bar
    now[0] = 10.0
    p.update("packing 0", particle_steps=1000, wall_s=3.0, compile_s=1.0)
    assert lines[-1].startswith("[eval 1] run 1/4 done (packing 0); 10 s so far")
    assert "eta 00:30" in lines[-1] and "500 particle-steps/s per worker (compile excluded)" in lines[-1]
    now[0] = 20.0
    p.update("packing 1", particle_steps=3000, wall_s=2.0)  # 4000 steps in 4 s stepping
    assert "eta 00:20" in lines[-1] and "1e+03 particle-steps/s" in lines[-1]
    p.close()
    assert lines[-1].startswith("[eval 1] 2 run(s) in 20 s on 2 worker(s)") and len(lines) == 3


def test_task_progress_bar_with_tqdm_and_silent_when_disabled(caplog):
    pytest.importorskip("tqdm")
    caplog.set_level(logging.INFO, logger="pembjax")
    buf, lines = io.StringIO(), []
    p = progress.TaskProgress("eval", 3, log=lines.append, file=buf)
    assert p.bar
    for k in range(3):
        p.update(f"run {k}", particle_steps=10, wall_s=1.0)
    p.close()
    assert "3/3 runs" in buf.getvalue() and len(lines) == 1  # the bar, then the closing line
    quiet = []
    q = progress.TaskProgress("eval", 2, log=quiet.append, enabled=False)
    q.update("x")
    q.close()
    assert not q.bar and quiet == []
