#!/usr/bin/env bash
# What the structure guard moves in docs/results.md: each seed method on the sets of §1-§3,
# with its guard (the default) and without (the papers' rules alone), one table.
#   scripts/guard_study.sh            -> out/guard/<set>-<on|off>.json and a Markdown table
set -euo pipefail
cd "$(dirname "$0")/.."
D="${VISLOC_DATA:-../shared/data}"
V="${VISLOC:-.venv/bin/visloc}"
PY="${VISLOC_PYTHON:-.venv/bin/python}"
O=out/guard
DB="$O/maps.db"
mkdir -p "$O"
# The seed methods' maps, as scripts/results.sh builds them.
SEED=(--set sift.target_features=0 --set sift.n_features=0)
LOOP="$O/loop-first-pass"
rm -rf "$LOOP" && mkdir -p "$LOOP"
for i in $(seq 1 40); do ln -s "$(realpath "$D/rtabmap-loop/samples/$i.jpg")" "$LOOP/$i.jpg"; done

$V map build "$D/corridor/ref" --layout sequence --method hierarchical --name corridor-h \
  --db "$DB" "${SEED[@]}" --replace
$V map index --db "$DB" --map corridor-h --method compact-topological --replace
$V map build "$LOOP" --layout sequence --method hierarchical --name loop-h --db "$DB" "${SEED[@]}" --replace
$V map build "$D/7scenes-redkitchen" --layout 7scenes --stride 5 --method hierarchical \
  --name kitchen-h --db "$DB" "${SEED[@]}" --replace

run() {  # set, then eval queries arguments
  local name=$1; shift
  for guard in true false; do
    $V eval queries --db "$DB" "$@" --set "guard.enabled=$guard" --report "$O/$name-$guard" \
      --json > "$O/$name-$guard.json"
  done
}
METHODS=(--method thesis-sift --method visloc-exhaustive --method hierarchical --method hierarchical-global)
run corridor --map corridor-h --queries "$D/corridor/query" --truth "$D/corridor/ground_truth.csv" \
  "${METHODS[@]}" --method compact-topological
run loop --map loop-h --queries "$D/rtabmap-loop/samples" --truth "$D/rtabmap-loop/loop_closures.csv" \
  "${METHODS[@]}"
run kitchen --map kitchen-h --layout 7scenes --queries "$D/7scenes-redkitchen" --stride 5 --offset 2 \
  "${METHODS[@]}"

"$PY" - "$O" <<'PY'
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
print("| set | method | recall@1 | localized (papers' rule -> guarded) | precision when localized | false positives |")
print("|---|---|---|---|---|---|")
fmt = lambda v: "–" if v is None else f"{v:.3f}"
for name in ("corridor", "loop", "kitchen"):
    on = json.loads((out / f"{name}-true.json").read_text())["methods"]
    off = json.loads((out / f"{name}-false.json").read_text())["methods"]
    for method in on:
        a, b = off[method], on[method]
        print(f"| {name} | {method} | {fmt(b['recall_at_1'])} | {fmt(a['localized_share'])} -> "
              f"{fmt(b['localized_share'])} | {fmt(a['precision_when_localized'])} -> "
              f"{fmt(b['precision_when_localized'])} | {fmt(a['false_positive_rate'])} -> "
              f"{fmt(b['false_positive_rate'])} |")
PY
