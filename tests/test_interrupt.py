"""Ctrl-C (SIGINT) and SIGTERM sent to a real ``visloc`` process: ``track``, ``eval queries``
and ``eval track`` write what they did, say so in one line and exit 130 / 143."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from tests.test_cli import visloc

pytestmark = pytest.mark.data


@pytest.fixture(scope="module")
def corridor_db(shared_data, tmp_path_factory) -> Path:
    db = tmp_path_factory.mktemp("interrupt") / "map.db"
    ref = shared_data / "corridor" / "ref"
    run = visloc("map", "build", str(ref), "--layout", "sequence", "--db", str(db), "--name", "c")
    assert run.returncode == 0, run.stderr
    return db


def _default_signals() -> None:
    # A test run in the background inherits SIGINT ignored; the command gets Ctrl-C's default.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _start(args: list[str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "visloc", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_signals,
    )


def stopped(args: list[str], started: Path, signal_number: int) -> subprocess.CompletedProcess[str]:
    """Run ``visloc args``, send the signal once ``started`` has a line, and wait for it."""
    process = _start(args)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and process.poll() is None:
        if started.exists() and started.read_text().count("\n") >= 3:
            break
        time.sleep(0.05)
    assert process.poll() is None, "the command finished before it could be interrupted"
    os.kill(process.pid, signal_number)
    out, err = process.communicate(timeout=240)
    return subprocess.CompletedProcess(args, process.returncode, out, err)


def test_an_interrupted_track_keeps_the_frames_done(corridor_db, shared_data, tmp_path):
    out = tmp_path / "track"
    query = shared_data / "corridor" / "query"
    args = ["track", str(query), "--db", str(corridor_db), "--map", "c", "--out", str(out)]
    for signal_number, code in ((signal.SIGINT, 130), (signal.SIGTERM, 143)):
        run = stopped(args, out / "frames.jsonl", signal_number)
        assert run.returncode == code, run.stderr
        # One line says what was kept (after the progress bar's last state).
        said = run.stderr.strip().splitlines()[-1]
        assert "Traceback" not in run.stderr
        tracked = (out / "frames.jsonl").read_text().splitlines()
        assert 3 <= len(tracked) < 111
        assert said.startswith(f"interrupted: {len(tracked)} frames tracked before the stop")
        assert all(json.loads(line)["schema"] == "visloc.track/1" for line in tracked)
        # The per-frame table and the trajectory file hold the same frames.
        assert (out / "queries.csv").read_text().count("\n") == len(tracked) + 1
        assert (out / "poses.tum").exists()
        (out / "frames.jsonl").unlink()


def _many_queries(shared_data: Path, folder: Path, copies: int) -> list[str]:
    """The corridor's second pass ``copies`` times over (each copy its own name, the same
    truth): a query set that takes far longer than the command's start to answer."""
    corridor = shared_data / "corridor"
    folder.mkdir()
    rows = (corridor / "ground_truth.csv").read_text().splitlines()
    truth = [rows[0]]
    for copy in range(copies):
        for row in rows[1:]:
            name, refs = row.split(",", 1)
            (folder / f"{copy:02d}{name}").symlink_to(corridor / "query" / name)
            truth.append(f"{copy:02d}{name},{refs}")
    (folder.parent / "truth.csv").write_text("\n".join(truth) + "\n")
    return ["--queries", str(folder), "--truth", str(folder.parent / "truth.csv")]


def test_interrupted_evaluations_keep_their_answers(corridor_db, shared_data, tmp_path):
    asked = _many_queries(shared_data, tmp_path / "queries", 8)  # 888 queries
    common = ["--db", str(corridor_db), "--map", "c", *asked]
    report = tmp_path / "report"
    # eval queries writes its files at the end: the signal comes a few seconds into the run
    # (the map loaded, some queries answered; the whole set takes several times longer).
    args = ["eval", "queries", *common, "--method", "thesis-sift", "--report", str(report)]
    run = _stopped_after(args, 5.0, signal.SIGTERM)
    assert run.returncode == 143, run.stderr
    line = run.stderr.strip().splitlines()[-1]
    assert line.startswith("interrupted: queries answered before the stop (thesis-sift ")
    answered = int(line.split("thesis-sift ")[1].split(" ")[0])
    rows = (report / "thesis-sift" / "queries.csv").read_text().count("\n") - 1
    assert 0 < answered == rows < 888
    assert json.loads((report / "metrics.json").read_text())["methods"]["thesis-sift"]
    tracked = tmp_path / "track"
    args = ["eval", "track", *common, "--report", str(tracked)]
    run = _stopped_after(args, 5.0, signal.SIGINT)
    assert run.returncode == 130, run.stderr
    line = run.stderr.strip().splitlines()[-1]
    assert line.startswith("interrupted: ") and "frames observed before the stop" in line
    observed = int(line.split("interrupted: ")[1].split(" ")[0])
    rows = (tracked / "visloc-track" / "queries.csv").read_text().count("\n") - 1
    assert 0 < observed == rows < 888


def _stopped_after(args: list[str], seconds: float, signal_number: int):
    """Run ``visloc args`` and send the signal after ``seconds`` of work (the map loaded)."""
    process = _start(args)
    time.sleep(seconds)
    assert process.poll() is None, "the command finished before it could be interrupted"
    os.kill(process.pid, signal_number)
    out, err = process.communicate(timeout=240)
    return subprocess.CompletedProcess(args, process.returncode, out, err)
