"""SIFT and ORB + TEBLID side by side, stage by stage, against their own extraction: single
queries and tracked streams on maps of each feature built from the same images.

Maps: the corridor's first pass (111 images), the kitchen's every 10th frame of 0-399 (40
images, 3-D). Queries: the corridor's second pass (111, then the same frames as a stream);
every 10th kitchen frame of 405-795 (40, ``--focal 512.4``, then as a stream, a camera moving
10 frames between two); and the kitchen's frames 405-794 as one stream at camera rate (390
frames, timestamps at 30 frames/s). Each feature runs in a fresh process, so its resident
memory (RSS, after every set) is its own. With ``--compare SRC``, the ORB map's queries run
by another checkout's ``src`` as well (words of floats, ``index.binary_words=false``, as ORB
maps were indexed before the tree of bits), and whether each answer (its JSON, timings aside)
is the same.

    cd bench && python binary_matching.py [--compare /path/to/old/src]

Builds the maps once under ../out/bench/ (SQLite). Prints Markdown tables (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from common import data_root, machine, resident_mib

OUT = Path(__file__).resolve().parents[1] / "out" / "bench"
#: ORB + TEBLID with words of bits (the default for a binary feature), SIFT, and ORB with
#: words of floats (as every ORB map was indexed before).
DB = OUT / "orb-maps.db"
SIFT_DB = OUT / "sift-maps.db"
FLOAT_DB = OUT / "orb-maps-float-words.db"
KITCHEN_FOCAL = 512.4
STAGES = ("features_ms", "retrieval_ms", "matching_ms", "verification_ms", "pose_ms")
FRAME_STAGES = ("features_ms", "guided_ms", "follow_ms", "pose_ms", "filter_ms")


def build_maps(db: Path, *settings: str) -> None:
    """The corridor and kitchen maps of ``db`` with these build settings, once."""
    if db.exists():
        return
    db.parent.mkdir(parents=True, exist_ok=True)
    data = data_root()
    build = [sys.executable, "-m", "visloc", "map", "build", "--db", str(db), *settings]
    subprocess.run(
        [*build, str(data / "corridor" / "ref"), "--layout", "sequence", "--name", "corridor"],
        check=True,
    )
    kitchen = [str(data / "7scenes-redkitchen"), "--layout", "7scenes", "--name", "kitchen"]
    kitchen += ["--stride", "10", "--until", "400", "--focal", str(KITCHEN_FOCAL)]
    subprocess.run([*build, *kitchen], check=True)


def _without_timings(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _without_timings(v) for k, v in value.items() if k != "timings"}
    if isinstance(value, list):
        return [_without_timings(v) for v in value]
    return round(value, 4) if isinstance(value, float) else value


def _kitchen(frames: range) -> list[Path]:
    scene = data_root() / "7scenes-redkitchen" / "frames"
    return [scene / f"frame-{k:06d}.color.jpg" for k in frames]


def _sets() -> dict[str, tuple[str, list[Path], float | None, float]]:
    """Each set: its map, frames, focal length and seconds between two frames of its stream."""
    corridor = sorted((data_root() / "corridor" / "query").glob("*.jpg"))
    return {
        "corridor": ("corridor", corridor, None, 1.0),
        "kitchen": ("kitchen", _kitchen(range(405, 800, 10)), KITCHEN_FOCAL, 1.0 / 3),
        "kitchen, camera rate": ("kitchen", _kitchen(range(405, 795)), KITCHEN_FOCAL, 1.0 / 30),
    }


def _stage_medians(timings: list[dict[str, float]], stages: tuple[str, ...]) -> dict[str, float]:
    return {s: float(np.median([t.get(s, 0.0) for t in timings])) for s in stages}


def run(db: Path) -> dict[str, Any]:
    """Every answer and the stage medians of each set, in this process (a stream at camera
    rate is tracked only: its frames one by one are the same queries as its neighbours')."""
    import visloc.api as visloc

    answers: dict[str, Any] = {}
    rows: dict[str, Any] = {}
    for name, (map_name, frames, focal, step) in _sets().items():
        with visloc.Map.open(str(db), map_name) as stored:
            located = [stored.locate(str(f), focal=focal) for f in frames] if step >= 0.1 else []
            tracker = stored.tracker()
            tracked = [
                tracker.update(str(f), timestamp=k * step, focal=focal)
                for k, f in enumerate(frames)
            ]
        answers[f"{name} tracked"] = [_without_timings(f.to_dict()) for f in tracked]
        frame = np.array([f.timings["frame_ms"] for f in tracked])
        extraction = np.array([f.timings["features_ms"] for f in tracked])
        row: dict[str, Any] = {
            "frame": _stage_medians([f.timings for f in tracked], FRAME_STAGES),
            "frame_ms": float(np.median(frame)),
            "frame_over_extraction": float(np.median(frame / extraction)),
            "stream_mean_over_extraction": float(frame.mean() / extraction.mean()),
            "followed": float(np.mean([f.followed for f in tracked])),
            "projected": float(np.mean([f.followed and "guided_ms" in f.timings
                                        and "follow_ms" not in f.timings for f in tracked])),
            "posed": float(np.mean([f.camera_pose is not None for f in tracked])),
        }  # fmt: skip
        if located:
            answers[name] = [_without_timings(a.to_dict()) for a in located]
            total = np.array([sum(a.timings.values()) for a in located])
            row["query"] = _stage_medians([a.timings for a in located], STAGES)
            row["query_ms"] = float(np.median(total))
            row["query_over_extraction"] = row["query_ms"] / row["query"]["features_ms"]
        rows[name] = row
    return {"answers": answers, "rows": rows, "rss_mib": resident_mib()}


def in_process(db: Path, src: Path | None = None) -> dict[str, Any]:
    """:func:`run` on ``db`` in a fresh process (with another checkout's ``src`` first on the
    path where given)."""
    with tempfile.TemporaryDirectory() as scratch:
        out = Path(scratch) / "run.json"
        path = [str(src)] if src is not None else []
        env = dict(os.environ, PYTHONPATH=os.pathsep.join([*path, str(Path(__file__).parent)]))
        command = [sys.executable, __file__, "--json", str(out), "--db", str(db)]
        subprocess.run(command, env=env, check=True)
        return json.loads(out.read_text())


def _print_queries(label: str, result: dict[str, Any]) -> None:
    for name, row in result["rows"].items():
        if "query" in row:
            stages = " | ".join(f"{row['query'][s]:.1f}" for s in STAGES)
            print(
                f"| {label} | {name} | {stages} | {row['query_ms']:.1f} "
                f"| {row['query_over_extraction']:.2f} | {result['rss_mib']:.0f} |"
            )


def _print_frames(label: str, result: dict[str, Any]) -> None:
    for name, row in result["rows"].items():
        stages = " | ".join(f"{row['frame'][s]:.1f}" for s in FRAME_STAGES)
        print(
            f"| {label} | {name} | {stages} | {row['frame_ms']:.1f} "
            f"| {row['frame_over_extraction']:.2f} | {row['stream_mean_over_extraction']:.2f} "
            f"| {row['followed']:.2f} | {row['projected']:.2f} | {row['posed']:.2f} |"
        )


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--compare", type=Path, help="Another checkout's src folder.")
    parser.add_argument("--json", type=Path, help="Write a run's result here (internal).")
    parser.add_argument("--db", type=Path, default=DB, help="The maps' database (internal).")
    args = parser.parse_args()
    if args.json is not None:
        args.json.write_text(json.dumps(run(args.db)))
        return
    build_maps(DB, "--set", "features.extractor=orb-teblid")
    build_maps(SIFT_DB)
    runs = {"ORB + TEBLID": in_process(DB), "SIFT": in_process(SIFT_DB)}
    if args.compare is not None:
        build_maps(FLOAT_DB, "--set", "features.extractor=orb-teblid", "--set",
                   "index.binary_words=false")  # fmt: skip
        runs["ORB, words of floats"] = in_process(FLOAT_DB)
        runs["ORB, words of floats, compared"] = in_process(FLOAT_DB, args.compare)
    print(f"machine: {machine()}\n")
    print(
        "| feature | set | extraction ms | retrieval ms | matching ms | verification ms "
        "| pose ms | query ms | query / extraction | RSS MiB |"
    )
    print("|" + " --- |" * 10)
    for label, result in runs.items():
        _print_queries(label, result)
    print(
        "\n| feature | set | extraction ms | by projection ms | verified follow ms | pose ms "
        "| filter ms | tracked frame ms | frame / extraction | stream mean / extraction "
        "| followed | by projection | posed |"
    )
    print("|" + " --- |" * 13)
    for label, result in runs.items():
        _print_frames(label, result)
    if args.compare is not None:
        this, other = runs["ORB, words of floats"], runs["ORB, words of floats, compared"]
        same = {
            k: sum(a == b for a, b in zip(v, other["answers"][k], strict=True))
            for k, v in this["answers"].items()
        }
        print(
            "\nanswers identical: "
            + ", ".join(f"{k} {n}/{len(this['answers'][k])}" for k, n in same.items())
        )


if __name__ == "__main__":
    main()
