"""The tracker's step along the place graph: a share of the belief walks from each place to
its neighbouring places (a door into the next room), where the capture order the belief moves
along does not join them (a folder per place, places joined by overlap or by a layout)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse


@dataclass(frozen=True)
class PlaceWalk:
    """One step to a neighbouring place, as three sparse maps: each image to its place, each
    place to its neighbours (shared evenly; a place without neighbours keeps its belief), and
    each place back to its images (shared evenly). O(images + edges) a frame."""

    to_places: sparse.csr_matrix
    step: sparse.csr_matrix
    to_images: sparse.csr_matrix

    @classmethod
    def of(cls, image_place: np.ndarray, edges: list[tuple[int, int]], n_places: int) -> PlaceWalk:
        """The walk over images in belief order (``image_place[k]``: image k's place number)
        and the places' edges (place numbers). An edge between places whose images follow each
        other somewhere in that order is left out: the belief already moves along it (a
        sequence's or a trajectory's edges are all such; walking them too only blurred the
        kitchen's tracked stream: recall 1.000 -> 0.983)."""
        n_images = len(image_place)
        steps = np.sort(np.stack([image_place[:-1], image_place[1:]], axis=1), axis=1)
        moves = np.unique(steps[steps[:, 0] != steps[:, 1]], axis=0)
        followed = {(a, b) for a, b in moves.tolist()}
        ones = np.ones(n_images)
        to_places = sparse.csr_matrix(
            (ones, (np.arange(n_images), image_place)), (n_images, n_places)
        )
        sizes = np.bincount(image_place, minlength=n_places).astype(np.float64)
        pairs = np.array(
            [
                (a, b)
                for a, b in edges
                if a != b and sizes[a] and sizes[b] and (min(a, b), max(a, b)) not in followed
            ],
            np.int64,
        ).reshape(-1, 2)
        both = np.concatenate([pairs, pairs[:, ::-1]])
        linked = sparse.csr_matrix(
            (np.ones(len(both)), (both[:, 0], both[:, 1])), (n_places, n_places)
        )
        linked.data[:] = 1.0  # an edge listed twice is one door
        alone = np.flatnonzero(np.asarray(linked.sum(axis=1)).ravel() == 0)
        linked = linked + sparse.csr_matrix(
            (np.ones(len(alone)), (alone, alone)), (n_places, n_places)
        )
        step = sparse.diags(1.0 / np.asarray(linked.sum(axis=1)).ravel()) @ linked
        to_images = sparse.csr_matrix(
            (1.0 / sizes[image_place], (image_place, np.arange(n_images))), (n_places, n_images)
        )
        return cls(to_places, sparse.csr_matrix(step), to_images)

    def walk(self, belief: np.ndarray) -> np.ndarray:
        """Where each row of ``belief`` (rows over images) lands after one step: the same mass,
        moved to the images of neighbouring places."""
        at_places = (self.to_places.T @ belief.T).T
        moved = (self.step.T @ at_places.T).T
        return np.asarray((self.to_images.T @ moved.T).T)
