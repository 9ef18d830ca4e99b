#!/usr/bin/env bash
# Reproduce docs/results.md on the shared data. Metrics go to out/results/<study>/metrics.json,
# plots and report.html beside them.
#   scripts/results.sh                  every study
#   scripts/results.sh compact          only some: node, hierarchical, compact, map3d
set -euo pipefail
cd "$(dirname "$0")/.."
D="${VISLOC_DATA:-../shared/data}"
V="${VISLOC:-.venv/bin/visloc}"
PY="${VISLOC_PYTHON:-.venv/bin/python}"
O=out/results
DB="$O/maps.db"
mkdir -p "$O"
STUDIES=("$@")
# The seed methods were measured with one SIFT pass at OpenCV's contrast threshold and every
# feature kept: their maps are built so (the default's feature budget is studied apart).
SEED=(--set sift.target_features=0 --set sift.n_features=0)
[ ${#STUDIES[@]} -gt 0 ] || STUDIES=(node hierarchical compact map3d)

node() {
  # 7-Scenes: every 4th frame (200) in 10 pose-derived places; held-out frames 2, 10, 18, ...
  $V map build "$D/7scenes-redkitchen" --layout 7scenes --stride 4 --name kitchen --db "$DB" "${SEED[@]}" --replace
  $V eval loo --db "$DB" --map kitchen --report "$O/kitchen-loo" --json > /dev/null
  $V eval queries --db "$DB" --map kitchen --layout 7scenes --queries "$D/7scenes-redkitchen" \
    --stride 8 --offset 2 --method visloc-exhaustive --method visloc --method thesis-sift --report "$O/kitchen-queries" --json > /dev/null
  $V eval mapsize --db "$DB" --map kitchen --max-images 100 --budgets 25,50,100,200,400,800,2000 \
    --report "$O/kitchen-mapsize" --json > /dev/null
  # 7-Scenes, sparse: every 20th frame (40) in 10 places; queries every 5th frame from 2.
  $V map build "$D/7scenes-redkitchen" --layout 7scenes --stride 20 --name kitchen-sparse --db "$DB" "${SEED[@]}" --replace
  $V eval queries --db "$DB" --map kitchen-sparse --layout 7scenes --queries "$D/7scenes-redkitchen" \
    --stride 5 --offset 2 --method visloc-exhaustive --method visloc --method thesis-sift --report "$O/kitchen-sparse-queries" --json > /dev/null
  # Corridor: the reference pass as a sequence (one place per image), the second pass as queries.
  $V map build "$D/corridor/ref" --layout sequence --name corridor --db "$DB" "${SEED[@]}" --replace
  $V eval queries --db "$DB" --map corridor --queries "$D/corridor/query" \
    --truth "$D/corridor/ground_truth.csv" --method visloc-exhaustive --method visloc --method thesis-sift \
    --report "$O/corridor-queries" --json > /dev/null
  # Corridor in places of 3 consecutive images, for the leave-one-out study.
  $V map build "$D/corridor/ref" --layout sequence --group 3 --name corridor-3 --db "$DB" "${SEED[@]}" --replace
  $V eval loo --db "$DB" --map corridor-3 --report "$O/corridor-loo" --json > /dev/null
  $V eval mapsize --db "$DB" --map corridor-3 --budgets 10,20,40,80,160 \
    --report "$O/corridor-mapsize" --json > /dev/null
}

hierarchical() {
  # One frame in five into the map (160), Places by Algorithm 1; queries: 160 other frames
  # (2, 7, 12, ...). Every method on the same split; "correct" = the returned view within
  # 0.5 m and 30 degrees of the query's true pose.
  $V map build "$D/7scenes-redkitchen" --layout 7scenes --stride 5 --method hierarchical \
    --name kitchen-h --db "$DB" "${SEED[@]}" --replace
  K=(--db "$DB" --map kitchen-h --layout 7scenes --queries "$D/7scenes-redkitchen" --stride 5 --offset 2)
  $V eval queries "${K[@]}" --method hierarchical --method hierarchical-global \
    --method thesis-sift --method visloc-exhaustive --report "$O/kitchen-h-queries" --json > /dev/null
  $V eval queries "${K[@]}" --method hierarchical --set retrieval.weighting=idf \
    --report "$O/kitchen-h-idf" --json > /dev/null
  $V eval queries "${K[@]}" --method hierarchical --set retrieval.places_considered=3 \
    --report "$O/kitchen-h-top3" --json > /dev/null
  # Corridor and loop: place recall (a returned view in the truth set).
  $V map build "$D/corridor/ref" --layout sequence --method hierarchical --name corridor-h \
    --db "$DB" "${SEED[@]}" --replace
  $V eval queries --db "$DB" --map corridor-h --queries "$D/corridor/query" \
    --truth "$D/corridor/ground_truth.csv" --method hierarchical --method hierarchical-global \
    --method thesis-sift --method visloc-exhaustive --report "$O/corridor-h-queries" --json > /dev/null
  # The loop's first traversal (images 1-40) as the map, the revisits (41-84) as queries.
  LOOP="$O/loop-first-pass"
  rm -rf "$LOOP" && mkdir -p "$LOOP"
  for i in $(seq 1 40); do ln -s "$(realpath "$D/rtabmap-loop/samples/$i.jpg")" "$LOOP/$i.jpg"; done
  $V map build "$LOOP" --layout sequence --method hierarchical --name loop-h --db "$DB" "${SEED[@]}" --replace
  $V eval queries --db "$DB" --map loop-h --queries "$D/rtabmap-loop/samples" \
    --truth "$D/rtabmap-loop/loop_closures.csv" --method hierarchical --method hierarchical-global \
    --method thesis-sift --method visloc-exhaustive --report "$O/loop-h-queries" --json > /dev/null
}

compact() {
  # Every 8th frame (100) in 10 pose-derived places; 20 held-out queries (4, 44, 84, ...).
  $V map build "$D/7scenes-redkitchen" --layout 7scenes --stride 8 --method compact-topological \
    --name kitchen-c --db "$DB" "${SEED[@]}" --replace
  $V eval compact --db "$DB" --map kitchen-c --layout 7scenes --queries "$D/7scenes-redkitchen" \
    --stride 40 --offset 4 --psis 100,500,1000,1512,2000 --eliminate 0.2,0.4,0.6,0.8 \
    --report "$O/kitchen-compact" --json > /dev/null
  # Selection trained on the first half of each place's images, evaluated on all.
  $V eval compact --db "$DB" --map kitchen-c --layout 7scenes --queries "$D/7scenes-redkitchen" \
    --stride 40 --offset 4 --psis 500 --eliminate 0.52 --set train_share=0.5 \
    --report "$O/kitchen-compact-half" --json > /dev/null
  # Corridor in places of 3 images; the second pass as queries.
  $V map build "$D/corridor/ref" --layout sequence --group 3 --method compact-topological \
    --name corridor-c --db "$DB" "${SEED[@]}" --replace
  $V eval compact --db "$DB" --map corridor-c --queries "$D/corridor/query" \
    --truth "$D/corridor/ground_truth.csv" --psis 100,500,1000,1512,2000 --eliminate 0.2,0.4,0.6,0.8 \
    --report "$O/corridor-compact" --json > /dev/null
}

map3d() {
  K7="$D/7scenes-redkitchen"
  # The colour camera's focal length from posed frame pairs.
  $V eval focal "$K7" --json > "$O/focal.json"
  # First half of the trajectory (every 10th of frames 0-399) as the 3D map, with the shipped
  # K for colour (before) and with the estimated colour focal (after); candidate queries every
  # 4th frame from 2, 40 kept, spread over the angle to the nearest overlapping scan.
  $V map build "$K7" --layout 7scenes --stride 10 --until 400 --name half-585 --db "$DB" "${SEED[@]}" --replace
  $V map build "$K7" --layout 7scenes --stride 10 --until 400 --focal 518.2 --name half \
    --db "$DB" "${SEED[@]}" --replace
  $V eval map3d "$K7" --db "$DB" --map half-585 --report "$O/map3d-half-585" --json > /dev/null
  $V eval map3d "$K7" --db "$DB" --map half --report "$O/map3d-half" --json > /dev/null
  # Rotation error inside / outside the mapped pass, and the recorded poses' own consistency.
  $PY scripts/rotation_study.py "$DB" half-585 --data "$D" > "$O/rotation-585.json"
  $PY scripts/rotation_study.py "$DB" half --data "$D" > "$O/rotation.json"
  # PnP inliers of right answers and of other buildings: the decision thresholds.
  $PY scripts/inlier_study.py "$DB" half --data "$D" > "$O/inliers-asift.json"
  $PY scripts/inlier_study.py "$DB" half --data "$D" --set asift.max_tilt=0 > "$O/inliers-sift.json"
  # The whole trajectory, every 20th frame: queries close to a scan.
  $V map build "$K7" --layout 7scenes --stride 20 --focal 518.2 --name all20 --db "$DB" "${SEED[@]}" --replace
  $V eval map3d "$K7" --db "$DB" --map all20 --report "$O/map3d-all20" --json > /dev/null
  # Unknown query camera: the map's K against a focal length estimated with the pose.
  for camera in map estimate; do
    $V eval queries --db "$DB" --map half --layout 7scenes --queries "$K7" --stride 20 --offset 5 \
      --method asift-3d --set asift.unknown_camera=$camera --report "$O/camera-$camera" \
      --json > /dev/null
  done
  # Registration without poses (error against the recorded poses in the summary), with the
  # shipped K for colour and with the estimated colour focal.
  $V map build "$K7" --layout 7scenes --stride 20 --ignore-poses --name registered-585 \
    --db "$DB" "${SEED[@]}" --replace --json > "$O/registered-585.json"
  $V map build "$K7" --layout 7scenes --stride 20 --focal 518.2 --ignore-poses --name registered \
    --db "$DB" "${SEED[@]}" --replace --json > "$O/registered.json"
  # Fewer scans (every 50th of the first half: 8), queries every 8th frame from 3.
  $V map build "$K7" --layout 7scenes --stride 50 --until 400 --focal 518.2 --name sparse8 \
    --db "$DB" "${SEED[@]}" --replace
  $V eval map3d "$K7" --db "$DB" --map sparse8 --stride 8 --offset 3 --report "$O/map3d-sparse8" \
    --json > /dev/null
}

for study in "${STUDIES[@]}"; do
  case "$study" in
    node|hierarchical|compact|map3d) "$study" ;;
    *) echo "unknown study $study (node, hierarchical, compact, map3d)" >&2; exit 2 ;;
  esac
done
echo "results in $O"
