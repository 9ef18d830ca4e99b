"""visloc's default pipeline: retrieval -> place-level matching -> verification -> pose.

1. Query features of the map's own local feature (at most ``query.max_features``, strongest
   first): RootSIFT unit rows, or ORB + TEBLID's packed bits (:mod:`visloc.features.registry`).
2. Retrieval: the query's words in the vocabulary tree, tf-idf over the inverted file, the
   ``retrieval.shortlist`` best images (cost: the postings of the query's words, not the map).
3. Place-level matching (``visloc.matching.places``): each query feature's nearest neighbour
   in every shortlisted image; it votes for a place when its match there is clearly closer
   than in any competing place. Places within ``voting.hops`` of each other in the map's
   graph do not compete, and a place's score sums the votes of its neighbourhood.
4. Verification of the best place's images: mutual matches, then a two-view model (MAGSAC++);
   the view is the image with most inliers.
5. Pose, where the map has 3-D points: the verified images' 2D-3D matches pooled, pycolmap's
   LO-RANSAC and refinement with the query camera (given, EXIF, the view's, or estimated).
6. Decision: ``not_found`` below ``decision.min_votes`` votes or ``decision.min_inliers``
   inliers; ``ambiguous`` when a rival scores over 1 / ``decision.place_ratio`` of the best.

A tracker that knows where the camera should be follows it instead (:meth:`follow`): by
projection from its predicted pose, or by verifying the images it expects; only where that
fails is the frame searched as above."""

from __future__ import annotations

import numpy as np

from visloc.errors import IncompatibleMapError
from visloc.features.registry import feature_names
from visloc.geometry.places import view_is_near
from visloc.index.binary_tree import tree_rows
from visloc.methods.base import FeatureLocalizer, StageClock
from visloc.methods.placevote.answer import (
    Outcome,
    Region,
    Verified,
    build_answer,
    followed_evidence,
    followed_outcome,
    search_evidence,
    searched_outcome,
)
from visloc.methods.placevote.decision import Evidence, Verdict, judge, shows_scene
from visloc.methods.placevote.guided import guided_follow
from visloc.methods.placevote.neighbourhood import Likeness
from visloc.methods.placevote.options import VislocOptions
from visloc.methods.placevote.pose import no_pose, pose_from_matches, unknown_camera
from visloc.methods.placevote.prepared import PreparedMap, prepare_map, reread
from visloc.methods.placevote.voting import Voted, vote, votes_per_image
from visloc.store import MapData
from visloc.types import Camera, CameraPose, Features, FrameEvidence, Localization


class VislocLocalizer(FeatureLocalizer):
    """Retrieval-first localization with place-level matching (see the module docstring)."""

    options: VislocOptions
    extractors = tuple(feature_names())
    runs_on_cluster = True
    prepared: PreparedMap

    def prepare(self, map_data: MapData) -> None:
        """Load the index, or attach to the map's shards on a cluster; features are read on
        demand (``map_data.features`` may be a bounded cache over the store)."""
        self.use_map_settings(map_data)  # also keeps the map (self._map)
        self.prepared = prepare_map(map_data, self.options, self.feature, self.name)

    @property
    def hops(self) -> int:
        """How many edges of the place graph a place's neighbourhood reaches."""
        return self.prepared.hops

    @property
    def likeness(self) -> Likeness | None:
        """How alike the map's images look by graph distance (None: not measured)."""
        return self.prepared.likeness

    def close(self) -> None:
        """Let go of the image search (shards on a cluster stay up for other callers)."""
        prepared = getattr(self, "prepared", None)
        if prepared is not None:
            prepared.search.close()

    def locate(self, rgb: np.ndarray, camera: Camera | None = None) -> Localization:
        """Where was this image taken? Retrieve, vote, verify, pose, decide (module doc)."""
        return self.observe(rgb, camera)[0]

    def observe(
        self,
        rgb: np.ndarray,
        camera: Camera | None = None,
        within: np.ndarray | None = None,
        predicted: np.ndarray | None = None,
    ) -> tuple[Localization, FrameEvidence | None]:
        """The answer of :meth:`locate` and the per-image evidence behind it (None: too few
        features to search). ``within`` and ``predicted`` (a camera-to-world pose): a
        tracker's expectation, followed first (:meth:`follow`)."""
        features, timings = self.extract(rgb)
        features = features.subset(self.options.query.max_features)
        too_few = self.too_few_features(features, timings)
        if too_few is not None:
            return too_few, None
        # Matching takes a binary feature's packed bits as they are (Hamming distances), a
        # float feature's unit rows; the vocabulary tree its own kind.
        query = tree_rows(self.prepared.tree, features.descriptors, self.feature.unit_rows)
        matched = features.descriptors if self.feature.binary else query
        if within is not None:
            seen = (matched, features, rgb.shape, camera)
            followed = self.follow(seen, within, timings, predicted)
            if followed is not None:
                return followed
        return self._search(query, matched, features, rgb.shape, camera, timings)

    def _search(
        self,
        query: np.ndarray,
        matched: np.ndarray,
        features: Features,
        shape: tuple[int, ...],
        camera: Camera | None,
        timings: dict[str, float],
    ) -> tuple[Localization, FrameEvidence]:
        """The search over the whole map (the module docstring, steps 2-6)."""
        stage = StageClock(timings)
        with stage("retrieval"):
            ids, similarity, query_cells = self._shortlist(query)
        with stage("matching"):
            best = self._nearest(matched, ids, query_cells)
        with stage("voting"):
            voted = self._vote(ids, best)
        with stage("verification"):
            region = self._verify_region(matched, features, voted)
        camera_pose, pose_note = None, None
        if self._wants_pose(region.evidence):
            with stage("pose"):
                camera_pose, pose_note = self._pose(matched, features, shape, camera, voted, region)
        verdict = self._judge(voted, region)
        outcome = searched_outcome(
            self.prepared, voted, region, verdict, similarity, camera_pose, self.hops, pose_note
        )
        floor = self.options.decision.min_inliers
        return self._answer(outcome, features, timings), search_evidence(
            voted, region.inliers, floor, outcome
        )

    def follow(
        self,
        query: tuple[np.ndarray, Features, tuple[int, ...], Camera | None],
        within: np.ndarray,
        timings: dict[str, float],
        predicted: np.ndarray | None = None,
    ) -> tuple[Localization, FrameEvidence] | None:
        """A tracked frame's search (``query``: its matched rows, features, image shape and
        camera) where the tracker expects it (``within``, map images most likely first): by
        projection from its ``predicted`` pose where the map has 3-D, else (or where that
        fails) those images verified and the pose from their pooled matches. None (then the
        whole map is searched) when none verifies ``decision.min_inliers``, or on a map with
        3-D when no pose near the expected view is found: a frame answered here has shown
        the expected view itself, not on the tracker's word."""
        matched, features, shape, camera = query
        stage = StageClock(timings)
        ids = self._expected(within)
        if len(ids) and predicted is not None and self._wants_guided():
            projected = ids[: self.options.follow.images]
            with stage("guided"):
                guided = guided_follow(
                    self.prepared, self.map_data, self.feature, self.options, query, projected,
                    predicted,
                )  # fmt: skip
            if guided is not None:
                view, verified, pose = guided.view, guided.verified, guided.camera_pose
                return self._followed(
                    projected, view, verified, pose, features, timings, "projection"
                )
        with stage("follow"):
            # Every expected image, not the first that passes: stopping there answered
            # look-alike stretches of the loop wrong (docs/results.md §12).
            verified = self._verify(matched, features, ids, list(range(len(ids))))
        inliers = {v.position: v.count for v in verified}
        if not verified or not shows_scene(max(inliers.values()), self.options.decision):
            return None
        view = max(verified, key=lambda v: inliers[v.position])  # ties: the most likely
        camera_pose = None
        if self._wants_pose(inliers[view.position]):
            with stage("pose"):
                camera_pose = self._followed_pose(features, shape, camera, ids, verified, view)
            if camera_pose is None:
                return None  # no pose, or the expected scene seen from elsewhere
        return self._followed(ids, view, verified, camera_pose, features, timings, "verification")

    def _followed(
        self,
        ids: np.ndarray,
        view: Verified,
        verified: list[Verified],
        camera_pose: CameraPose | None,
        features: Features,
        timings: dict[str, float],
        matched_by: str,
    ) -> tuple[Localization, FrameEvidence]:
        """A followed frame's answer (``matched_by`` "projection" or "verification", said in
        its details) and the evidence a tracker weighs of it."""
        inliers = {v.position: v.count for v in verified}
        counts = np.array([inliers.get(k, 0) for k in range(len(ids))], np.int64)
        outcome = followed_outcome(
            self.prepared, ids, counts, view, verified, camera_pose, matched_by
        )
        floor = self.options.decision.min_inliers
        return self._answer(outcome, features, timings), followed_evidence(counts, floor, outcome)

    # The search's stages (the module docstring's steps), each on the previous one's result.

    def _shortlist(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Retrieval: the shortlist's ids, similarities and the query's vocabulary cells,
        following the map first when it changed since this process prepared."""
        ids, similarity, query_cells = self.retrieve(query, self._shortlist_size())
        if not self.prepared.is_current(ids):
            # The map changed since this process prepared (its shards were synced, or they
            # return images it has not seen): follow it, and ask again.
            self.prepare(reread(self.map_data))
            ids, similarity, query_cells = self.retrieve(query, self._shortlist_size())
            if not self.prepared.knows(ids):
                name = self.map_data.info.name
                raise IncompatibleMapError(
                    f"map {name!r}: its shards hold images the map does not: run "
                    f"'visloc cluster sync --map {name}'"
                )
        return ids, similarity, query_cells

    def retrieve(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``k`` map images the inverted file scores highest for the unit rows
        ``query``: their ids, tf-idf similarities, and each feature's vocabulary cells."""
        tree = self.prepared.tree
        query_cells = tree.top_cells(query, max(1, self.options.voting.cells))
        words = tree.assign(query, query_cells[:, 0])
        ids, similarity = self.prepared.search.top(words, k)
        return ids, similarity, query_cells

    def _nearest(self, matched: np.ndarray, ids: np.ndarray, query_cells: np.ndarray) -> np.ndarray:
        """Place-level matching: each voting feature's nearest distance in each shortlisted
        image (within its vocabulary cells where ``voting.cells`` is set)."""
        voters = self._voters(matched)
        cells = query_cells[: len(voters)] if self.options.voting.cells > 0 else None
        return self.prepared.search.nearest(voters, ids, cells, self.options.voting.map_features)

    def _vote(self, ids: np.ndarray, best: np.ndarray) -> Voted:
        """The place-level vote of the nearest distances."""
        map_places = np.array([self.prepared.place_of[int(i)] for i in ids], np.int64)
        return vote(ids, best, map_places, self.prepared.reach, self.prepared.voting_ratio)

    def _verify_region(self, matched: np.ndarray, features: Features, voted: Voted) -> Region:
        """Verification of the winner's neighbourhood: its best-voted images, and the
        retrieval's two best wherever they are (when no feature tells places apart, these
        still show whether the scene is here); the view among them (:meth:`_view`)."""
        region = np.flatnonzero(voted.near[voted.winner][voted.image_place])
        image_votes = votes_per_image(voted, region)
        by_votes = region[np.argsort(-image_votes[region], kind="stable")]
        home = [k for k in by_votes.tolist() if voted.image_place[k] == voted.winner][:1]
        first = [*home, *by_votes[: self.options.verification.images].tolist(), 0, 1]
        chosen = [k for k in dict.fromkeys(first) if k < len(voted.ids)]
        verified = self._verify(matched, features, voted.ids, chosen)
        inliers = {v.position: v.count for v in verified}
        view = self._view(voted, verified, inliers, image_votes)
        return Region(by_votes, image_votes, verified, inliers, view)

    def _pose(
        self,
        matched: np.ndarray,
        features: Features,
        shape: tuple[int, ...],
        camera: Camera | None,
        voted: Voted,
        region: Region,
    ) -> tuple[CameraPose | None, str | None]:
        """The metric pose from the verified images' matches and, verified for the pose
        alone, more of the neighbourhood's best-voted images (``pose.images`` in all); or
        why there is none before trying (an unknown camera)."""
        view = self.prepared.images[int(voted.ids[region.view.position])]
        note = unknown_camera(camera, view, (shape[1], shape[0]), self.options.pose)
        if note is not None:
            return None, note
        checked = {v.position for v in region.verified}
        more = [k for k in region.by_votes[: self.options.pose.images].tolist() if k not in checked]
        pooled = region.verified
        if more:
            pooled = pooled + self._verify(matched, features, voted.ids, more)
        matches = [v.matches for v in pooled]
        found = pose_from_matches(features, shape, camera, matches, view, self.options.pose)
        return found, None if found is not None else no_pose(self.options.pose)

    def _judge(self, voted: Voted, region: Region) -> Verdict:
        """The decision on the vote and the verified images."""
        inliers = region.inliers
        evidence = Evidence(
            names=[self.prepared.place_names[int(p)] for p in voted.places],
            scores=voted.scores,
            rival_scores=voted.rival_scores,
            rival=voted.rival,
            competes=voted.competes[voted.winner],
            winner=voted.winner,
            view_inliers=inliers[region.view.position],
            evidence_inliers=region.evidence,
            verified=[
                (int(voted.image_place[v.position]), inliers[v.position]) for v in region.verified
            ],
        )
        return judge(evidence, self.options.decision)

    # Following a tracked frame.

    def _expected(self, within: np.ndarray) -> np.ndarray:
        """The expected map images this map has, most likely first, at most a shortlist."""
        listed = dict.fromkeys(int(i) for i in np.asarray(within).tolist())
        chosen = [i for i in listed if i in self.prepared.images]
        return np.array(chosen[: self.options.retrieval.shortlist], np.int64)

    def _followed_pose(
        self,
        features: Features,
        shape: tuple[int, ...],
        camera: Camera | None,
        ids: np.ndarray,
        verified: list[Verified],
        view: Verified,
    ) -> CameraPose | None:
        """A followed frame's pose from the expected images' pooled matches, None where
        there is none or it lies farther from the view than a near view may."""
        view_image = self.prepared.images[int(ids[view.position])]
        matches = [v.matches for v in verified]
        pose = pose_from_matches(features, shape, camera, matches, view_image, self.options.pose)
        if pose is None or not view_is_near(np.asarray(pose.camera_to_world), view_image.pose):
            return None
        return pose

    # Helpers both paths share.

    def _answer(
        self, outcome: Outcome, features: Features, timings: dict[str, float]
    ) -> Localization:
        return build_answer(
            outcome,
            self.prepared,
            method=self.name,
            n_features=len(features),
            top_k=self.options.decision.top_k,
            timings=timings,
        )

    @property
    def gives_poses(self) -> bool:
        """Whether a localized answer has a metric pose: poses on, and the map has 3-D."""
        return self.options.pose.enabled and self.prepared.has_points

    def _wants_guided(self) -> bool:
        """Whether a followed frame is matched by projection first (on, the map has 3-D)."""
        return self.options.follow.guided and self.gives_poses

    def _wants_pose(self, evidence_inliers: int) -> bool:
        """Whether a pose is estimated: on, the map has 3-D, and the scene shows."""
        return self.gives_poses and shows_scene(evidence_inliers, self.options.decision)

    def _voters(self, matched: np.ndarray) -> np.ndarray:
        """The query rows that vote: its ``voting.query_features`` strongest (all: the query's
        matched rows themselves, which a cluster shares once for both rounds)."""
        strongest = self.options.voting.query_features
        return matched if not strongest or strongest >= len(matched) else matched[:strongest]

    def _view(
        self,
        voted: Voted,
        verified: list[Verified],
        inliers: dict[int, int],
        image_votes: np.ndarray,
    ) -> Verified:
        """The answer's view: the verified image with most inliers in the winning place, else
        its neighbourhood, else anywhere (votes break ties); the winner's own first (§14)."""
        near = voted.near[voted.winner]
        in_region = [v for v in verified if near[voted.image_place[v.position]]]
        at_home = [v for v in in_region if voted.image_place[v.position] == voted.winner]
        return max(
            at_home or in_region or verified,
            key=lambda v: (inliers[v.position], image_votes[v.position]),
        )

    def _shortlist_size(self) -> int:
        """The shortlist: ``retrieval.shortlist`` images, at most ``max_share`` of the map."""
        retrieval = self.options.retrieval
        return min(retrieval.shortlist, max(1, int(retrieval.max_share * self.prepared.n_indexed)))

    def _verify(
        self, matched: np.ndarray, features: Features, ids: np.ndarray, order: list[int]
    ) -> list[Verified]:
        """Mutual matches and a two-view model for some of the images (positions in ids)."""
        if not order:
            return []
        found = self.prepared.search.verify(
            matched,
            features.keypoints,
            [int(ids[position]) for position in order],
            self.prepared.verification,
        )
        return [Verified(int(p), m) for p, m in zip(order, found, strict=True)]
