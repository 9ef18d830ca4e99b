"""Place policies: how a build turns images into places (topological nodes) and edges.

* ``layout``: the places the dataset's layout defines (a folder per place, a CSV column);
* ``sequence``: every ``group`` consecutive images form a place, consecutive places joined;
* ``poses``: k-means over camera position and ``heading_weight`` x viewing direction
  (``visloc.geometry.places``), numbered in the order the trajectory enters them;
* a method's own (the hierarchical method's colour clusters, Tseng et al.'s Algorithm 1, in
  :mod:`visloc.methods.hierarchical.places`), proposed at build time through
  :func:`labelled_places`.

``auto`` takes the layout's own policy. Each returns the dataset with places and edges set and
every image assigned, images in the same order.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass
from typing import Literal

import numpy as np

from visloc.config import bounded
from visloc.errors import DatasetError
from visloc.geometry.places import cluster_poses, trajectory_edges
from visloc.io.layouts import Dataset, PlaceSpec


@dataclass(frozen=True)
class PlaceOptions:
    """Which place policy a build applies, and its parameters."""

    policy: Literal["auto", "layout", "sequence", "poses"] = "auto"
    #: sequence: consecutive images per place.
    group: int = bounded(1, 1, 1_000_000)
    #: poses: number of places to derive.
    n_places: int = bounded(10, 1, 100_000)
    #: poses: metres a unit of viewing direction counts as.
    heading_weight: float = bounded(1.0, 0.0, 1000.0)


def assign_places(dataset: Dataset, options: PlaceOptions) -> Dataset:
    """The dataset with places by the chosen policy (``auto``: the layout's own)."""
    policy = (dataset.place_policy or "layout") if options.policy == "auto" else options.policy
    if policy == "layout":
        if not dataset.places or any(not r.place for r in dataset.images):
            raise DatasetError(
                f"the {dataset.layout} layout gives no places: choose --set places.policy="
                "sequence or poses"
            )
        return dataset
    if policy == "sequence":
        return sequence_places(dataset, options.group)
    if policy == "poses":
        return pose_places(dataset, options.n_places, options.heading_weight)
    raise DatasetError(f"unknown place policy {policy!r}")


def sequence_places(dataset: Dataset, group: int = 1) -> Dataset:
    """Every ``group`` consecutive images form a place named after its first image's stem."""
    if group < 1:
        raise DatasetError(f"--group must be at least 1, got {group}")
    images = dataset.images
    names = [images[start].path.stem for start in range(0, len(images), group)]
    if len(set(names)) < len(names):  # stems repeat across sub-folders: number the places
        names = [f"place-{k:04d}" for k in range(len(names))]
    places = [PlaceSpec(name) for name in names]
    assigned = [dataclasses.replace(r, place=names[i // group]) for i, r in enumerate(images)]
    edges = [(a, b, 1.0) for a, b in itertools.pairwise(names)]
    return dataclasses.replace(dataset, images=assigned, places=places, edges=edges)


def pose_places(dataset: Dataset, n_places: int, heading_weight: float) -> Dataset:
    """Places from k-means over the images' poses, and edges the trajectory passes along."""
    if any(r.pose is None for r in dataset.images):
        raise DatasetError("the poses place policy needs a pose for every image")
    poses = np.stack([np.asarray(r.pose) for r in dataset.images])  # all checked above
    labels, centres = cluster_poses(poses, n_places, heading_weight)
    names = [f"place-{i:02d}" for i in range(len(centres))]
    places = [
        PlaceSpec(
            name,
            description=f"pose cluster {i} of {len(centres)}",
            attributes={"centre": [float(v) for v in centres[i]], "heading_weight": heading_weight},
        )
        for i, name in enumerate(names)
    ]
    return labelled_places(dataset, labels, names, places)


def labelled_places(
    dataset: Dataset, labels: np.ndarray, names: list[str], places: list[PlaceSpec]
) -> Dataset:
    """The dataset with image k in place ``names[labels[k]]``, and an edge between the places
    of consecutive images wherever the label changes."""
    images = [
        dataclasses.replace(r, place=names[label])
        for r, label in zip(dataset.images, labels, strict=True)
    ]
    edges = [(names[a], names[b], float(n)) for a, b, n in trajectory_edges(labels)]
    return dataclasses.replace(dataset, images=images, places=places, edges=edges)
