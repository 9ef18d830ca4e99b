"""Every method's answers on a few shared queries and two tracked streams, as one JSON file
with the timings taken out: run before and after a change that must not change behaviour,
then compare.

    python scripts/answers_snapshot.py out/before.json
    python scripts/answers_snapshot.py out/after.json --compare out/before.json

Maps (built once into a scratch SQLite file beside the output): the corridor's first pass (a
sequence, every method's index) and a 7-Scenes stretch with 3-D (frames 0-399, stride 20, the
hierarchical and compact indexes). Queries: every 10th frame of the corridor's second pass and
six held-out kitchen frames, answered by every registered method (asift-3d on the kitchen
only, the map it needs); streams: 40 corridor frames and 30 kitchen frames through the tracker.
Exits 1 naming the first answers that differ.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path
from typing import Any

import visloc.api as visloc
from visloc.errors import VislocError
from visloc.methods import methods

DATA = Path(os.environ.get("VISLOC_DATA", Path(__file__).resolve().parents[2] / "shared" / "data"))
#: Fields that measure time, not the answer.
TIMING_KEYS = {"timings", "elapsed_ms", "latency_ms"}
KITCHEN_FOCAL = 512.4


def without_timings(value: Any) -> Any:
    """The answer's JSON with every timing field removed (they differ run to run)."""
    if isinstance(value, dict):
        return {k: without_timings(v) for k, v in value.items() if k not in TIMING_KEYS}
    if isinstance(value, list):
        return [without_timings(v) for v in value]
    if isinstance(value, float):
        return round(value, 6)
    return value


def build_maps(db: Path) -> None:
    """The corridor and kitchen maps with the indexes every method needs."""
    if db.exists():
        return
    visloc.build(DATA / "corridor" / "ref", str(db), layout="sequence", name="corridor")
    kitchen = ["layout.stride=20", "layout.until=400", f"layout.focal={KITCHEN_FOCAL}"]
    visloc.build(
        DATA / "7scenes-redkitchen", str(db), layout="7scenes", name="kitchen", settings=kitchen
    )
    for name in ("corridor", "kitchen"):
        with visloc.Map.open(str(db), name) as stored:
            stored.index("hierarchical")
            stored.index("compact-topological")


def located(stored: visloc.Map, images: list[Path], method: str, focal: float | None) -> list:
    """Each image's answer (a method that cannot serve the map: its refusal, once)."""
    try:
        return [
            without_timings(stored.locate(str(image), method=method, focal=focal).to_dict())
            for image in images
        ]
    except VislocError as exc:
        return [{"refused": f"{type(exc).__name__}: {exc}"}]


def tracked(stored: visloc.Map, images: list[Path], focal: float | None) -> list:
    tracker = stored.tracker()
    return [
        without_timings(tracker.update(str(image), timestamp=float(k), focal=focal).to_dict())
        for k, image in enumerate(images)
    ]


def snapshot(db: Path) -> dict[str, Any]:
    """Every method's answers on both maps and the two tracked streams."""
    corridor = sorted((DATA / "corridor" / "query").glob("*.jpg"))
    frames = DATA / "7scenes-redkitchen" / "frames"
    kitchen = [frames / f"frame-{k:06d}.color.jpg" for k in range(410, 800, 65)]
    stream = [frames / f"frame-{k:06d}.color.jpg" for k in range(400, 430)]
    out: dict[str, Any] = {}
    with visloc.Map.open(str(db), "corridor") as stored:
        for name in methods():
            out[f"corridor/{name}"] = located(stored, corridor[::10], name, None)
        out["corridor/track"] = tracked(stored, corridor[:40], None)
    with visloc.Map.open(str(db), "kitchen") as stored:
        for name in methods():
            shown = kitchen[:3] if name == "asift-3d" else kitchen
            out[f"kitchen/{name}"] = located(stored, shown, name, KITCHEN_FOCAL)
        out["kitchen/track"] = tracked(stored, stream, KITCHEN_FOCAL)
    return out


def differences(before: dict[str, Any], after: dict[str, Any]) -> list[str]:
    """Where two snapshots differ: a line per differing answer (its key and position)."""
    lines = [f"{key}: only in one snapshot" for key in sorted(set(before) ^ set(after))]
    for key in sorted(set(before) & set(after)):
        old, new = before[key], after[key]
        if len(old) != len(new):
            lines.append(f"{key}: {len(old)} answers before, {len(new)} after")
            continue
        pairs = enumerate(zip(old, new, strict=True))
        lines += [f"{key}[{k}] differs" for k, (a, b) in pairs if a != b]
    return lines


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("out", type=Path)
    parser.add_argument("--compare", type=Path, help="A snapshot to compare with.")
    parser.add_argument("--db", type=Path, help="The scratch map database (default: beside OUT).")
    args = parser.parse_args()
    db = args.db or args.out.with_name("answers-snapshot.db")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    build_maps(db)
    answers = snapshot(db)
    args.out.write_text(json.dumps(answers, indent=1, sort_keys=True))
    if args.compare is None:
        print(f"{sum(len(v) for v in answers.values())} answers in {args.out}")
        return 0
    found = differences(json.loads(args.compare.read_text()), answers)
    for line in found[:20]:
        print(line)
    print(f"{len(found)} answers differ" if found else "identical answers")
    return 1 if found else 0


if __name__ == "__main__":
    sys.exit(main())
