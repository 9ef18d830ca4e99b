"""The compact-topological study: plain SIFT, outlier removal, entropy selection at each Ψ and
codebooks, compared by precision at 60 % recall, place accuracy, map size and time.

Every variant is evaluated through the same CompactLocalizer the CLI uses, on in-memory
artefacts made by the same stages as the build; query features are extracted once.

Precision at 60 % recall (the study's accuracy): the map's images are ranked by the query's
votes; going down the ranking until 60 % of the correct images are found, the share of
retrieved images that are correct. Correct images: those in the query's true place (7-Scenes,
pose-derived places) or listed in its ground truth (corridor CSV).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from visloc.errors import DatasetError
from visloc.eval import plots
from visloc.eval.queries import names_image
from visloc.eval.report import Section
from visloc.features import extract_features
from visloc.features.options import FeatureSettings
from visloc.io.images import load_image
from visloc.io.layouts import Query
from visloc.methods import configure
from visloc.methods.compact.index import (
    KEY,
    CompactIndex,
    CompactIndexOptions,
    MapRows,
    compact_index,
    learn_selection,
    remove_outliers,
)
from visloc.methods.compact.localizer import CompactLocalizer
from visloc.methods.indexing import ARTEFACT_NAME
from visloc.session import MapSession
from visloc.store import MapData
from visloc.types import Features

RECALL_LEVEL = 0.6
RECALL_GRID = np.linspace(0.1, 1.0, 10)


def precision_at_recall(scores: np.ndarray, correct: np.ndarray, level: float) -> float:
    """Precision of the ranking by score when ``level`` of the correct items are retrieved."""
    order = np.argsort(-scores, kind="stable")
    hits = np.cumsum(correct[order])
    needed = math.ceil(level * correct.sum())
    if needed == 0:
        return float("nan")
    depth = int(np.searchsorted(hits, needed)) + 1
    return float(hits[depth - 1] / depth)


def correct_images(query: Query, map_data: MapData) -> np.ndarray:
    """Boolean over map images: which are right for this query."""
    if query.truth_images:
        return np.array([names_image(query.truth_images, i.name) for i in map_data.images])
    if query.truth_place is None:
        raise DatasetError("the compact study needs queries with a true place or true images")
    return np.array([map_data.place_name(i.place_id) == query.truth_place for i in map_data.images])


def _variant_map(map_data: MapData, artefact: CompactIndex) -> MapData:
    return dataclasses.replace(
        map_data, artefacts={(KEY, ARTEFACT_NAME): (artefact.options, artefact.to_arrays())}
    )


@dataclass(frozen=True)
class _Variant:
    """One row of the study: its label, what it keeps, its map and the localizer's stage."""

    label: str
    info: dict[str, Any]
    map_data: MapData
    stage: str
    codebook: bool


def compact_study(
    map_data: MapData,
    queries: list[Query],
    out_dir: Path,
    *,
    psis: list[int],
    eliminated: list[float],
    options: CompactIndexOptions | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> tuple[dict[str, Any], Section]:
    """Run every variant on the queries; the table, Fig.-3-style sweep and PR curves."""
    options = options or CompactIndexOptions()
    settings = FeatureSettings.from_dict(map_data.info.feature_options)
    query_features, extraction_ms = _query_features(queries, settings)
    truth = [correct_images(q, map_data) for q in queries]
    rows = MapRows.of(
        [map_data.place_name(i.place_id) for i in map_data.images],
        [map_data.features[i.id].descriptors for i in map_data.images],
    )
    outlier_keep = remove_outliers(rows, options)
    variants = _variants(map_data, rows, outlier_keep, psis, eliminated, options)
    rows_out, curves = [], {}
    for step, variant in enumerate(variants, start=1):
        row, curve = _score_variant(variant, map_data, query_features, truth)
        row["extraction_ms"] = float(np.median(extraction_ms))  # the same features for all
        rows_out.append(row)
        curves[variant.label] = curve
        if progress is not None:
            progress(step, len(variants))
    plain_bytes = rows_out[0]["bytes_at_8_per_number"]
    for row in rows_out:
        row["size_vs_plain_pct"] = round(100.0 * row["bytes_at_8_per_number"] / plain_bytes, 1)
    metrics = {
        "map": map_data.info.name,
        "queries": len(queries),
        "outliers_removed_pct": round(100.0 * (1 - outlier_keep.mean()), 2),
        "variants": rows_out,
    }
    section = Section(
        title=f"Compact topological map on '{map_data.info.name}'",
        text=(
            f"{len(queries)} queries; outlier removal dropped "
            f"{metrics['outliers_removed_pct']} % of keypoints. Precision at 60 % recall "
            "ranks the map's images by the query's votes."
        ),
        tables=[("variants (like the paper's Table 1)", rows_out)],
        figures=_figures(rows_out, curves, psis, eliminated, options, out_dir),
    )
    return metrics, section


def _query_features(
    queries: list[Query], settings: FeatureSettings
) -> tuple[list[Features], list[float]]:
    """Each query's features and the ms their extraction took."""
    query_features: list[Features] = []
    extraction_ms = []
    for query in queries:
        started = time.perf_counter()
        query_features.append(extract_features(load_image(query.path), settings))
        extraction_ms.append((time.perf_counter() - started) * 1000.0)
    return query_features, extraction_ms


def _default_psi(psis: list[int], options: CompactIndexOptions) -> int:
    return options.n_categories if options.n_categories in psis else psis[0]


def _variants(
    map_data: MapData,
    rows: MapRows,
    outlier_keep: np.ndarray,
    psis: list[int],
    eliminated: list[float],
    options: CompactIndexOptions,
) -> list[_Variant]:
    """Plain SIFT, outlier removal alone, entropy selection at every Ψ and share eliminated,
    and the codebook at the default Ψ and share."""
    image_ids = [i.id for i in map_data.images]
    models = {
        psi: learn_selection(
            *rows.training(outlier_keep, options.train_share), len(rows.names), psi, options.seed
        )
        for psi in psis
    }
    default_psi = _default_psi(psis, options)
    base = compact_index(rows, image_ids, outlier_keep, models[default_psi], options)
    variants = [
        _Variant("plain SIFT", {"psi": None, "kept": 1.0}, map_data, "plain", False),
        _Variant(
            "outlier removal",
            {"psi": None, "kept": float(outlier_keep.mean())},
            _variant_map(map_data, base),
            "outliers",
            False,
        ),
    ]
    for psi in psis:
        for share in sorted(set(eliminated) | {1.0 - options.keep_fraction}):
            kept = dataclasses.replace(options, keep_fraction=1.0 - share, n_categories=psi)
            arts = compact_index(rows, image_ids, outlier_keep, models[psi], kept)
            selected = float(arts.selected_keep.mean())
            variants.append(
                _Variant(
                    f"entropy Ψ={psi} eliminate {share:.0%}",
                    {"psi": psi, "kept": selected, "eliminated": share},
                    _variant_map(map_data, arts),
                    "selected",
                    False,
                )
            )
            if psi == default_psi and abs(share - (1.0 - options.keep_fraction)) < 1e-9:
                variants.append(
                    _Variant(
                        f"codebook Ψ={psi}",
                        {"psi": psi, "kept": selected},
                        _variant_map(map_data, arts),
                        "selected",
                        True,
                    )
                )
    return variants


def _score_variant(
    variant: _Variant,
    map_data: MapData,
    query_features: list[Features],
    truth: list[np.ndarray],
) -> tuple[dict[str, Any], tuple[list[float], list[float]]]:
    """One variant's row of the table (precision at 60 % recall, place accuracy, size,
    matching time) and its precision/recall curve."""
    method = configure(
        "compact-topological",
        [f'compact.stage="{variant.stage}"', f"compact.codebook={str(variant.codebook).lower()}"],
    )
    with MapSession.over(variant.map_data) as session:
        localizer = session.prepare(method)
        assert isinstance(localizer, CompactLocalizer)
        precisions, place_hits, match_ms, pr = [], [], [], []
        image_place = np.array(
            [localizer.place_names.index(map_data.place_name(i.place_id)) for i in map_data.images]
        )
        for features, correct in zip(query_features, truth, strict=True):
            votes = localizer.vote(features)
            precisions.append(precision_at_recall(votes.images, correct, RECALL_LEVEL))
            pr.append([precision_at_recall(votes.images, correct, r) for r in RECALL_GRID])
            match_ms.append(votes.match_ms)
            # The voted place is right when it holds a correct image.
            place_hits.append(int(np.argmax(votes.places)) in set(image_place[correct]))
        n = localizer.n_map_features
    codebook = variant.codebook
    row = {
        "variant": variant.label,
        "psi": variant.info["psi"],
        "kept_pct": round(100.0 * variant.info["kept"], 1),
        "precision_at_60_recall": float(np.nanmean(precisions)),
        "place_accuracy": float(np.mean(place_hits)),
        "features": n,
        # uint8 descriptor + 4 float32 keypoint numbers; codewords: 128 float32.
        "bytes_stored": n * (128 * 4) if codebook else n * (128 + 4 * 4),
        "bytes_at_8_per_number": n * 128 * 8 if codebook else n * (128 + 4) * 8,
        "extraction_ms": None,  # the study's, set by the caller
        "matching_ms": float(np.median(match_ms)),
    }
    return row, (RECALL_GRID.tolist(), np.nanmean(np.array(pr), axis=0).tolist())


def _figures(
    rows_out: list[dict[str, Any]],
    curves: dict[str, tuple[list[float], list[float]]],
    psis: list[int],
    eliminated: list[float],
    options: CompactIndexOptions,
    out_dir: Path,
) -> list[Path]:
    """The Fig.-3-style sweep of precision against the share eliminated, and PR curves."""
    sweep = {
        f"Ψ={psi}": [
            r["precision_at_60_recall"]
            for r in rows_out
            if r["psi"] == psi and r["variant"].startswith("entropy")
        ]
        for psi in psis
    }
    shares = sorted(set(eliminated) | {1.0 - options.keep_fraction})
    default_label = (
        f"entropy Ψ={_default_psi(psis, options)} eliminate {1.0 - options.keep_fraction:.0%}"
    )
    return [
        plots.line_plot(
            [100 * s for s in shares],
            sweep,
            out_dir / "compact_selection.png",
            xlabel="keypoints eliminated by entropy selection (%)",
            ylabel="precision at 60 % recall",
            title="Precision against the share eliminated (per Ψ)",
        ),
        plots.pr_plot(
            {k: v for k, v in curves.items() if not k.startswith("entropy") or k == default_label},
            out_dir / "compact_pr.png",
        ),
    ]
