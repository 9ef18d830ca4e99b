"""A discrete Bayes filter over a map's images for a moving camera (Markov localization).

The state is a belief over (speed, map image) along the map's capture order, plus one more
hypothesis: "not in this map". Each frame:

1. **Predict**: the speed mostly persists (``persistence``; a walker or a robot keeps its pace
   for many frames), or follows the distance odometry measured where it is given; each speed
   moves its belief that many images along the capture order (fractions interpolate), then
   spreads by ``spread`` images (the pace is not exact). A
   ``teleport`` share goes anywhere on the map (the camera was carried elsewhere: kidnap), a
   ``leave`` share to "not in this map", and "not in this map" re-enters the map uniformly
   at ``enter``.
2. **Observe**: the single-frame search's evidence (:class:`visloc.types.FrameEvidence`) as a
   log likelihood per image: its place's score in the decision, the votes of the place's map
   neighbourhood (each vote a log distance ratio; one frame's features are far from
   independent, hence ``vote_weight`` < 1; ``evidence = "own"``: the image's share of its
   place's own votes instead) and, for verified images, the inliers above the chance-level
   floor the decision was calibrated to against images of other buildings. "Not in this
   map" is scored by the frame's own background — the ``background_quantile`` of the
   shortlist's scores, what an image of the shortlist gets when it is not the place — and by
   whether the frame verified anything at all: a frame of another building rarely does
   (``chance_verify``), this stream's own frames as often as they have so far. Images off the
   shortlist saw nothing (0).
3. **Estimate**: the image with most belief, and the belief within ``window`` images of it.

Every step is vectorised over the map; a step costs O(speeds x images).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from scipy.ndimage import gaussian_filter1d

from visloc.config import bounded
from visloc.tracking.walk import PlaceWalk
from visloc.types import FrameEvidence

#: Speeds along the capture order, in map images per frame, before ``max_speed`` scales them
#: (a map sampled every 10th frame is passed at 0.1 by a full-rate stream).
SPEEDS = (-1.0, -0.5, -0.25, -0.125, -0.05, 0.0, 0.05, 0.125, 0.25, 0.5, 1.0)


@dataclass(frozen=True)
class TrackingOptions:
    """The tracker's motion and observation models (``--set tracking.field=value``)."""

    #: The fastest pace considered, in map images per frame (speeds from 1/20 of it up).
    max_speed: float = bounded(2.0, 0.01, 100.0)
    #: The chance a frame keeps the previous frame's pace.
    persistence: float = bounded(0.98, 0.0, 1.0)
    #: How far (map images, one standard deviation) the belief spreads each frame.
    spread: float = bounded(0.5, 0.05, 50.0)
    #: Per frame: the share of belief carried anywhere on the map, the share that leaves the
    #: map, and the share of "not in this map" that comes back.
    teleport: float = bounded(0.002, 0.0, 0.5)
    #: The share that walks to a neighbouring place by the place graph
    #: (:mod:`visloc.tracking.walk`).
    neighbour: float = bounded(0.01, 0.0, 0.5)
    leave: float = bounded(0.02, 0.0, 0.5)
    enter: float = bounded(0.1, 0.0, 1.0)
    #: The weight of one vote (a log distance ratio) and of one verified inlier above the
    #: chance-level floor, in log likelihood; the caps bound what one frame can say.
    vote_weight: float = bounded(0.35, 0.0, 10.0)
    inlier_weight: float = bounded(0.2, 0.0, 10.0)
    vote_cap: float = bounded(30.0, 0.0, 1e6)
    inlier_cap: int = bounded(100, 0, 100_000)
    #: What a shortlisted image scores: "neighbourhood", its place's score in the decision
    #: (the votes of the places within ``voting.hops``: look-alike neighbours share them), or
    #: "own", its share of its own place's votes (corridor: recall 0.71 against 0.93).
    evidence: Literal["own", "neighbourhood"] = "neighbourhood"
    #: "Not in this map" gets the votes of this quantile of the shortlist.
    background_quantile: float = bounded(0.9, 0.0, 1.0)
    #: The answer's support: the belief within this many images of the best one...
    window: int = bounded(2, 0, 1000)
    #: ...must reach this for ``localized``.
    localized_mass: float = bounded(0.6, 0.0, 1.0)
    #: Frames below it in a row, after a fix, before the status is ``lost``.
    lost_after: int = bounded(3, 1, 10_000)
    #: ``localized`` also needs a frame among the last this many whose own search supports
    #: an image near the answer (0: the belief alone)...
    support_frames: int = bounded(1, 0, 10_000)
    #: ...by verifying it above the chance-level floor, or by scoring it more than this many
    #: votes above the shortlist's background (0: the answer is in the frame's own top share,
    #: ``1 - background_quantile``, of its shortlist). A frame that shows nothing of the place
    #: the belief holds is not answered ``localized`` on the belief's word alone.
    support_votes: float = bounded(0.0, 0.0, 1e6)
    #: How often a frame of another building verifies an image above the floor: none of 900
    #: did in the decision's calibration (docs/results.md §8), so 1 % bounds it from above.
    #: Against how often this stream's own frames do, a frame that verifies nothing is
    #: evidence for "not in this map".
    chance_verify: float = bounded(0.01, 1e-6, 0.5)
    #: While ``localized``, a frame is followed: this many map images, those with most
    #: predicted belief, verified (no retrieval, no vote: the cost of a tracked frame); only
    #: where none verifies the chance-level floor is it searched over the whole map. Every
    #: ``global_every``-th frame is searched over the whole map anyway. 0: every frame is.
    local_images: int = bounded(2, 0, 1000)
    global_every: int = bounded(5, 1, 10_000)
    #: The most map images a stream may be tracked over (the state's size is bounded by it).
    max_images: int = bounded(200_000, 1, 10_000_000)
    #: The trail's smoothing (:mod:`visloc.tracking.trail`): the share of the way to each new
    #: position (1: the raw poses), and the fastest the camera moves (m/s) before a jump
    #: restarts it.
    trail_gain: float = bounded(0.5, 0.01, 1.0)
    trail_max_speed: float = bounded(3.0, 0.01, 1000.0)


def speeds(options: TrackingOptions) -> np.ndarray:
    """The speeds the belief holds (map images per frame)."""
    return np.array(SPEEDS) * options.max_speed


def uniform_belief(n_speeds: int, n_images: int) -> tuple[np.ndarray, float]:
    """No idea where: every (speed, image) alike, nothing on "not in this map"."""
    return np.full((n_speeds, n_images), 1.0 / (n_speeds * n_images)), 0.0


def _shifted(row: np.ndarray, by: float) -> np.ndarray:
    """``row`` moved ``by`` images along the order (linear interpolation; what runs off an
    end is lost)."""
    positions = np.arange(len(row), dtype=np.float64)
    return np.interp(positions - by, positions, row, left=0.0, right=0.0)


def pace_weights(options: TrackingOptions, pace: float) -> np.ndarray:
    """How well each speed fits a pace measured by odometry (map images this frame, either
    way along the capture order): a Gaussian on the speed's magnitude, a quarter of the pace
    wide (at least 0.05 images)."""
    width = max(0.25 * pace, 0.05)
    return np.exp(-0.5 * ((np.abs(speeds(options)) - pace) / width) ** 2)


def predict(
    belief: np.ndarray,
    off_map: float,
    options: TrackingOptions,
    pace: float | None = None,
    places: PlaceWalk | None = None,
) -> tuple[np.ndarray, float]:
    """The belief one frame later, before the frame is seen (the module docstring, step 1);
    ``pace``: how far odometry says the camera moved, in map images (:func:`pace_weights`);
    ``places``: the map's place graph, along which ``neighbour`` of it walks."""
    n_speeds, n_images = belief.shape
    per_image = belief.sum(axis=0)
    mixed = options.persistence * belief + (1.0 - options.persistence) * per_image / n_speeds
    if pace is not None:
        weighted = mixed * pace_weights(options, pace)[:n_speeds, None]
        total = float(weighted.sum())
        if total > 0:
            mixed = weighted * (float(mixed.sum()) / total)
    moved = np.stack([_shifted(mixed[k], by) for k, by in enumerate(speeds(options)[:n_speeds])])
    moved = gaussian_filter1d(moved, options.spread, axis=1, mode="constant", truncate=3.0)
    if places is not None and options.neighbour > 0:
        moved = (1.0 - options.neighbour) * moved + options.neighbour * places.walk(moved)
    on_map = float(moved.sum())
    if on_map > 0:
        moved *= (1.0 - off_map) / on_map  # what ran off the ends stays on the map
    uniform = 1.0 / (n_speeds * n_images)
    stay = 1.0 - options.teleport - options.leave
    belief = stay * moved + (options.teleport * (1.0 - off_map) + options.enter * off_map) * uniform
    off_map = (1.0 - options.enter) * off_map + options.leave * (1.0 - off_map)
    total = float(belief.sum()) + off_map
    return belief / total, off_map / total


def verify_rate(verified: int, frames: int) -> float:
    """How often an on-map frame of this stream verifies an image above the floor: Laplace's
    estimate from ``verified`` of ``frames``, kept within [0.01, 0.99]."""
    return float(np.clip((verified + 1.0) / (frames + 2.0), 0.01, 0.99))


def image_rows(evidence: FrameEvidence, position: dict[int, int]) -> np.ndarray:
    """Each shortlisted image's row in the belief (capture order; -1: not tracked over)."""
    return np.array([position.get(int(i), -1) for i in evidence.image_ids], np.int64)


def scores(evidence: FrameEvidence, options: TrackingOptions) -> np.ndarray:
    """Each shortlisted image's votes as the observation weighs them (capped)."""
    chosen = evidence.neighbourhood if options.evidence == "neighbourhood" else evidence.votes
    return np.minimum(np.asarray(chosen, np.float64), options.vote_cap)


def background(evidence: FrameEvidence, options: TrackingOptions) -> float:
    """What an image of a retrieved shortlist scores when it is not the place: the
    ``background_quantile`` of the shortlist's scores."""
    votes = scores(evidence, options)
    return float(np.quantile(votes, options.background_quantile)) if len(votes) else 0.0


def log_likelihood(
    evidence: FrameEvidence,
    position: dict[int, int],
    n_images: int,
    options: TrackingOptions,
    on_map_verify: float = 0.5,
) -> tuple[np.ndarray, float]:
    """Per map image (capture order) and for "not in this map", the frame's log likelihood
    (the module docstring, step 2); ``on_map_verify`` is how often this stream's on-map
    frames verify (:func:`verify_rate`). A followed frame (only the images the tracker
    expected verified) has no votes: its inliers say where, its verification whether."""
    rows = image_rows(evidence, position)
    known = rows >= 0
    above = np.clip(np.asarray(evidence.inliers) - evidence.inlier_floor, 0, options.inlier_cap)
    votes = scores(evidence, options)
    level = background(evidence, options)
    score = options.vote_weight * votes + options.inlier_weight * above
    per_image = np.zeros(n_images)
    np.maximum.at(per_image, rows[known], score[known])
    chance = options.chance_verify
    if bool(evidence.verified.any()):
        verified = np.log(chance / on_map_verify)
    else:
        verified = np.log((1.0 - chance) / (1.0 - on_map_verify))
    return per_image, options.vote_weight * level + float(verified)


def update(
    belief: np.ndarray, off_map: float, per_image: np.ndarray, off_map_log: float
) -> tuple[np.ndarray, float]:
    """The predicted belief times the frame's likelihood, normalised (in log space: a
    frame's likelihood ratios can exceed a float's range)."""
    top = max(float(per_image.max(initial=0.0)), off_map_log)
    weights = np.exp(per_image - top)
    posterior = belief * weights[None, :]
    off = off_map * float(np.exp(off_map_log - top))
    total = float(posterior.sum()) + off
    if not np.isfinite(total) or total <= 0:
        return belief, off_map
    return posterior / total, off / total


@dataclass(frozen=True)
class Estimate:
    """Where the belief says the camera is: the best image (capture order), the belief within
    the window around it, and on "not in this map"."""

    image: int
    mass: float
    off_map: float


def estimate(belief: np.ndarray, off_map: float, options: TrackingOptions) -> Estimate:
    """The best image and the belief behind it (the module docstring, step 3)."""
    per_image = belief.sum(axis=0)
    best = int(per_image.argmax())
    low, high = max(0, best - options.window), best + options.window + 1
    return Estimate(best, float(per_image[low:high].sum()), float(off_map))


def most_likely(belief: np.ndarray, count: int) -> np.ndarray:
    """The ``count`` images (capture order) with most belief, most first."""
    per_image = belief.sum(axis=0)
    count = min(count, len(per_image))
    top = np.argpartition(-per_image, count - 1)[:count]
    return top[np.argsort(-per_image[top], kind="stable")]
