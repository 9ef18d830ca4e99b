"""ORB + TEBLID queries and tracked streams, stage by stage, against their own extraction: the
corridor's second pass on a map of its first (111 queries, then the same frames as a stream)
and every 10th kitchen frame of 405-795 on a stride-10 map of frames 0-399 (40 queries, then
as a stream), both maps of ORB + TEBLID features with words of bits (the default). With
``--compare SRC``, the same maps with words of floats (``index.binary_words=false``, as every
ORB map was indexed before) run by this code and by another checkout's ``src`` (the code
before, in a subprocess): their stage times, and whether every answer (its JSON, timings
aside) is the same — Hamming matching against float products of the unit rows.

    cd bench && python binary_matching.py [--compare /path/to/old/src]

Builds the maps once under ../out/bench/ (SQLite). Prints a Markdown table (docs/benchmarks.md).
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
#: Words of bits (the default), and words of floats (as maps were indexed before).
DB = OUT / "orb-maps.db"
FLOAT_DB = OUT / "orb-maps-float-words.db"
KITCHEN_FOCAL = 512.4
STAGES = ("features_ms", "retrieval_ms", "matching_ms", "verification_ms", "pose_ms")


def build_maps(db: Path, *settings: str) -> None:
    if db.exists():
        return
    db.parent.mkdir(parents=True, exist_ok=True)
    data, orb = data_root(), ["--set", "features.extractor=orb-teblid", *settings]
    build = [sys.executable, "-m", "visloc", "map", "build", "--db", str(db), *orb]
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


def run(db: Path) -> dict[str, Any]:
    """Every answer and the stage medians of both maps of ``db``, in this process."""
    import visloc.api as visloc

    data = data_root()
    sets = {
        "corridor": (sorted((data / "corridor" / "query").glob("*.jpg")), None),
        "kitchen": (
            [
                data / "7scenes-redkitchen" / "frames" / f"frame-{k:06d}.color.jpg"
                for k in range(405, 800, 10)
            ],
            KITCHEN_FOCAL,
        ),
    }
    answers: dict[str, Any] = {}
    rows: dict[str, Any] = {}
    for name, (frames, focal) in sets.items():
        with visloc.Map.open(str(db), name) as stored:
            single = [stored.locate(str(f), focal=focal) for f in frames]
            tracker = stored.tracker()
            tracked = [
                tracker.update(str(f), timestamp=float(k), focal=focal)
                for k, f in enumerate(frames)
            ]
        answers[name] = [_without_timings(a.to_dict()) for a in single]
        answers[f"{name} tracked"] = [_without_timings(f.to_dict()) for f in tracked]
        stage = {s: float(np.median([a.timings.get(s, 0.0) for a in single])) for s in STAGES}
        total = float(np.median([sum(a.timings.values()) for a in single]))
        frame = np.array([f.timings["frame_ms"] for f in tracked])
        extraction = np.array([f.timings["features_ms"] for f in tracked])
        rows[name] = {
            **stage,
            "query_ms": total,
            "query_over_extraction": total / stage["features_ms"],
            "frame_ms": float(np.median(frame)),
            "frame_over_extraction": float(np.median(frame / extraction)),
            "stream_mean_over_extraction": float(frame.mean() / extraction.mean()),
            "followed": float(np.mean([f.followed for f in tracked])),
        }
    return {"answers": answers, "rows": rows, "rss_mib": resident_mib()}


def _print(label: str, result: dict[str, Any]) -> None:
    for name, row in result["rows"].items():
        stages = " | ".join(f"{row[s]:.1f}" for s in STAGES)
        print(
            f"| {label} | {name} | {stages} | {row['query_ms']:.1f} "
            f"| {row['query_over_extraction']:.2f} | {row['frame_ms']:.1f} "
            f"| {row['frame_over_extraction']:.2f} | {row['stream_mean_over_extraction']:.2f} "
            f"| {row['followed']:.2f} | {result['rss_mib']:.0f} |"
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
    build_maps(DB)
    print(f"machine: {machine()}")
    print(
        "| code | set | extraction ms | retrieval ms | matching ms | verification ms | pose ms "
        "| query ms | query / extraction | tracked frame ms | frame / extraction "
        "| stream mean / extraction | followed | RSS MiB |"
    )
    print("|" + " --- |" * 14)
    _print("this, words of bits", run(DB))
    if args.compare is not None:
        build_maps(FLOAT_DB, "--set", "index.binary_words=false")
        this = run(FLOAT_DB)
        _print("this, words of floats", this)
        with tempfile.TemporaryDirectory() as scratch:
            out = Path(scratch) / "compared.json"
            env = dict(os.environ, PYTHONPATH=f"{args.compare}{os.pathsep}{Path(__file__).parent}")
            command = [sys.executable, __file__, "--json", str(out), "--db", str(FLOAT_DB)]
            subprocess.run(command, env=env, check=True)
            other = json.loads(out.read_text())
        _print("compared, words of floats", other)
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
