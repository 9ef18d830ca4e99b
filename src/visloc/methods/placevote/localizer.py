"""visloc's default pipeline: retrieval -> place-level matching -> verification -> pose.

1. Query features of the map's own local feature (at most ``query.max_features``, strongest
   first), as unit rows (RootSIFT; ORB + TEBLID's bits as ±1/16: :mod:`visloc.features.registry`).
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
6. Decision: ``not_found`` when the best place has fewer than ``decision.min_votes`` or its
   best view fewer than ``decision.min_inliers`` inliers; ``ambiguous`` when a competing place
   scores more than 1 / ``decision.place_ratio`` of the best; else ``localized``.

A tracker that knows where the camera should be follows it instead (:meth:`follow`): only the
images it expects are verified, and only where none verifies the floor is the frame searched
as above.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from visloc.errors import IncompatibleMapError
from visloc.features.registry import feature_names
from visloc.geometry.places import assign_to_places, view_is_near
from visloc.index.vocabulary_tree import VocabularyTree
from visloc.methods.base import (
    FeatureLocalizer,
    elapsed_ms,
    view_of,
)
from visloc.methods.placevote.decision import Evidence, Verdict, judge
from visloc.methods.placevote.neighbourhood import Likeness
from visloc.methods.placevote.options import VislocOptions
from visloc.methods.placevote.pose import pose_from_matches
from visloc.methods.placevote.prepared import PreparedMap, prepare_map
from visloc.methods.placevote.search import ImageMatches
from visloc.methods.placevote.voting import Voted, image_share_of_votes, vote, votes_per_image
from visloc.store import MapData
from visloc.types import (
    Camera,
    CameraPose,
    Candidate,
    Features,
    FrameEvidence,
    Localization,
    PlaceScore,
)


@dataclass
class _Verified:
    position: int  # in the shortlist
    matches: ImageMatches

    @property
    def inliers(self) -> np.ndarray:
        """Which mutual matches agree with the two-view model."""
        return self.matches.inliers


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
        """Where was this image taken? Retrieve, vote, verify, pose, decide (the module
        docstring)."""
        return self.observe(rgb, camera)[0]

    def observe(
        self, rgb: np.ndarray, camera: Camera | None = None, within: np.ndarray | None = None
    ) -> tuple[Localization, FrameEvidence | None]:
        """The answer of :meth:`locate` and the per-image evidence behind it (None when the
        image has too few features to search). ``within``: a tracker's expectation, map
        images most likely first: they are verified first (:meth:`follow`), and only where
        none verifies above the floor is the whole map searched."""
        options = self.options
        features, timings = self.extract(rgb)
        features = features.subset(options.query.max_features)
        too_few = self.too_few_features(features, timings)
        if too_few is not None:
            return too_few, None
        query = self.feature.unit_rows(features.descriptors, 1.0)
        if within is not None:
            followed = self.follow(query, features, rgb.shape, camera, within, timings)
            if followed is not None:
                return followed
        return self._search(query, features, rgb.shape, camera, timings)

    def _search(
        self,
        query: np.ndarray,
        features: Features,
        shape: tuple[int, ...],
        camera: Camera | None,
        timings: dict[str, float],
    ) -> tuple[Localization, FrameEvidence]:
        """The search over the whole map (the module docstring, steps 2-6)."""
        options = self.options
        started = time.perf_counter()
        ids, similarity, query_cells = self._shortlist(query)
        timings["retrieval_ms"] = elapsed_ms(started)
        started = time.perf_counter()
        voters = self._voters(query)
        cells = query_cells[: len(voters)] if options.voting.cells > 0 else None
        best = self.prepared.search.nearest(voters, ids, cells, options.voting.map_features)
        timings["matching_ms"] = elapsed_ms(started)
        started = time.perf_counter()
        map_places = np.array([self.prepared.place_of[int(i)] for i in ids], np.int64)
        voted = vote(ids, best, map_places, self.prepared.reach, self.prepared.voting_ratio)
        timings["voting_ms"] = elapsed_ms(started)
        started = time.perf_counter()
        by_votes, image_votes, verified = self._verify_region(query, features, voted)
        timings["verification_ms"] = elapsed_ms(started)
        inliers = {v.position: int(v.inliers.sum()) for v in verified}
        view = self._view(voted, verified, inliers, image_votes)
        # Evidence that the scene is in the map at all: the best verified image anywhere.
        evidence = max(inliers.values())
        camera_pose = None
        if (
            options.pose.enabled
            and self.prepared.has_points
            and evidence >= options.decision.min_inliers
        ):
            started = time.perf_counter()
            camera_pose = self._pose(
                query, features, shape, camera, voted, by_votes, verified, view
            )
            timings["pose_ms"] = elapsed_ms(started)
        verdict = self._judge(voted, verified, inliers, view.position)
        return self._answer(
            verdict,
            features,
            voted,
            similarity,
            verified,
            inliers,
            image_votes,
            view,
            camera_pose,
            timings,
        ), self._frame_evidence(voted, inliers)

    def follow(
        self,
        query: np.ndarray,
        features: Features,
        shape: tuple[int, ...],
        camera: Camera | None,
        within: np.ndarray,
        timings: dict[str, float],
    ) -> tuple[Localization, FrameEvidence] | None:
        """A tracked frame's search: the map images a tracker expects (``within``, most
        likely first) verified — no retrieval, no vote — the view the one with most inliers,
        and the pose from their pooled matches. None (the frame is then searched over the
        whole map) when none verifies ``decision.min_inliers``, the chance-level floor, or,
        where the map has 3-D, when they give no pose or one farther from the view than a
        near view may be (the expected scene seen from elsewhere): a frame answered here has
        shown the expected view itself, not on the tracker's word."""
        started = time.perf_counter()
        listed = dict.fromkeys(int(i) for i in np.asarray(within).tolist())
        chosen = [i for i in listed if i in self.prepared.images]
        ids = np.array(chosen[: self.options.retrieval.shortlist], np.int64)
        floor = self.options.decision.min_inliers
        # Every expected image, not the first that passes: stopping there answered look-alike
        # stretches of the loop wrong (docs/results.md §12).
        verified = self._verify(query, features, ids, list(range(len(ids)))) if len(ids) else []
        timings["follow_ms"] = elapsed_ms(started)
        inliers = {v.position: int(v.inliers.sum()) for v in verified}
        if not verified or max(inliers.values()) < floor:
            return None
        view = max(verified, key=lambda v: inliers[v.position])  # ties: the most likely
        view_id = int(ids[view.position])
        camera_pose = None
        if self.options.pose.enabled and self.prepared.has_points:
            started = time.perf_counter()
            camera_pose = pose_from_matches(
                features,
                shape,
                camera,
                [v.matches for v in verified],
                self.prepared.images[view_id].intrinsics,
                self.options.pose,
            )
            timings["pose_ms"] = elapsed_ms(started)
            view_pose = self.prepared.images[view_id].pose
            if camera_pose is None or not view_is_near(
                np.asarray(camera_pose.camera_to_world), view_pose
            ):
                return None  # no pose, or the expected scene seen from elsewhere
        counts = np.array([inliers[k] for k in range(len(ids))], np.int64)
        candidates = self._candidates(ids, counts, verified, view.position)
        place = self.prepared.place_names[self._answer_place(view_id, camera_pose)]
        answer = Localization(
            status="localized",
            method=self.name,
            n_features=len(features),
            place=place,
            score=float(inliers[view.position]),
            view=view_of(candidates[0], self.prepared.images[view_id].pose),
            camera_pose=camera_pose,
            candidates=candidates[: self.options.decision.top_k],
            places=[PlaceScore(place, float(inliers[view.position]))],
            timings=timings,
            details={
                "followed": len(ids),
                "shortlist": len(ids),
                "view_inliers": inliers[view.position],
                "evidence_inliers": inliers[view.position],
            },
        )
        nothing = np.zeros(len(ids))
        evidence = FrameEvidence(ids, nothing, nothing, counts, floor, True)
        return answer, evidence

    def _judge(
        self, voted: Voted, verified: list[_Verified], inliers: dict[int, int], view: int
    ) -> Verdict:
        """The decision on the vote and the verified images (``view``: the view's position)."""
        evidence = Evidence(
            names=[self.prepared.place_names[int(p)] for p in voted.places],
            scores=voted.scores,
            rival_scores=voted.rival_scores,
            rival=voted.rival,
            competes=voted.competes[voted.winner],
            winner=voted.winner,
            view_inliers=inliers[view],
            evidence_inliers=max(inliers.values()),
            verified=[(int(voted.image_place[v.position]), inliers[v.position]) for v in verified],
        )
        return judge(evidence, self.options.decision)

    def _frame_evidence(self, voted: Voted, inliers: dict[int, int]) -> FrameEvidence:
        """What a tracker weighs of this search, per shortlisted image."""
        return FrameEvidence(
            image_ids=voted.ids,
            votes=image_share_of_votes(voted),
            neighbourhood=voted.scores[voted.image_place],
            inliers=np.array([inliers.get(k, -1) for k in range(len(voted.ids))], np.int64),
            inlier_floor=self.options.decision.min_inliers,
        )

    def _shortlist(self, query: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Retrieval: the shortlist's ids, similarities and the query's vocabulary cells,
        following the map first when it changed since this process prepared."""
        ids, similarity, query_cells = self.retrieve(query, self._shortlist_size())
        if (
            self.prepared.search.indexed != self.prepared.n_indexed
            or not {int(i) for i in ids} <= self.prepared.images.keys()
        ):
            # The map changed since this process prepared (its shards were synced, or they
            # return images it has not seen): follow it, and ask again.
            self._follow_map()
            ids, similarity, query_cells = self.retrieve(query, self._shortlist_size())
            if not {int(i) for i in ids} <= self.prepared.images.keys():
                name = self.map_data.info.name
                raise IncompatibleMapError(
                    f"map {name!r}: its shards hold images the map does not: run "
                    f"'visloc cluster sync --map {name}'"
                )
        return ids, similarity, query_cells

    def _voters(self, query: np.ndarray) -> np.ndarray:
        """The query features that vote: its ``voting.query_features`` strongest (all: the
        query itself, which a cluster shares once for both rounds)."""
        strongest = self.options.voting.query_features
        return query if not strongest or strongest >= len(query) else query[:strongest]

    def _verify_region(
        self, query: np.ndarray, features: Features, voted: Voted
    ) -> tuple[np.ndarray, np.ndarray, list[_Verified]]:
        """Verification of the winner's neighbourhood: its images by votes, each image's
        votes, and the verified images (the region's best-voted, and the retrieval's two best
        wherever they are: when no feature tells places apart, these still show whether the
        scene is here)."""
        ids = voted.ids
        region = np.flatnonzero(voted.near[voted.winner][voted.image_place])
        image_votes = votes_per_image(voted, region)
        by_votes = region[np.argsort(-image_votes[region], kind="stable")]
        home = [k for k in by_votes.tolist() if voted.image_place[k] == voted.winner][:1]
        first = [*home, *by_votes[: self.options.verification.images].tolist(), 0, 1]
        chosen = [k for k in dict.fromkeys(first) if k < len(ids)]
        return by_votes, image_votes, self._verify(query, features, ids, chosen)

    def _pose(
        self,
        query: np.ndarray,
        features: Features,
        shape: tuple[int, ...],
        camera: Camera | None,
        voted: Voted,
        by_votes: np.ndarray,
        verified: list[_Verified],
        view: _Verified,
    ) -> CameraPose | None:
        """The metric pose from the verified images' matches and, verified for the pose
        alone, more of the neighbourhood's best-voted images (``pose.images`` in all)."""
        checked = {v.position for v in verified}
        more = [k for k in by_votes[: self.options.pose.images].tolist() if k not in checked]
        pooled = verified + self._verify(query, features, voted.ids, more) if more else verified
        view_intrinsics = self.prepared.images[int(voted.ids[view.position])].intrinsics
        return pose_from_matches(
            features,
            shape,
            camera,
            [v.matches for v in pooled],
            view_intrinsics,
            self.options.pose,
        )

    def _view(
        self,
        voted: Voted,
        verified: list[_Verified],
        inliers: dict[int, int],
        image_votes: np.ndarray,
    ) -> _Verified:
        """The answer's view: the verified image with most inliers in the winning place, else
        in its neighbourhood, else anywhere (votes break ties)."""
        near = voted.near[voted.winner]
        in_region = [v for v in verified if near[voted.image_place[v.position]]]
        at_home = [v for v in in_region if voted.image_place[v.position] == voted.winner]
        return max(
            at_home or in_region or verified,
            key=lambda v: (inliers[v.position], image_votes[v.position]),
        )

    def _answer(
        self,
        verdict: Verdict,
        features: Features,
        voted: Voted,
        similarity: np.ndarray,
        verified: list[_Verified],
        inliers: dict[int, int],
        image_votes: np.ndarray,
        view: _Verified,
        camera_pose: CameraPose | None,
        timings: dict[str, float],
    ) -> Localization:
        """The answer, built once from the verdict and the evidence."""
        ids, winner, scores = voted.ids, voted.winner, voted.scores
        candidates = self._candidates(ids, image_votes, verified, view.position)
        place_scores = [
            PlaceScore(self.prepared.place_names[int(voted.places[k])], float(scores[k]))
            for k in voted.ranked[:5]
        ]
        view_id = int(ids[view.position])
        view_candidate = next(c for c in candidates if c.image_id == view_id)
        found = verdict.status != "not_found"
        return Localization(
            status=verdict.status,
            method=self.name,
            n_features=len(features),
            place=self.prepared.place_names[self._answer_place(view_id, camera_pose)]
            if found
            else None,
            score=float(scores[winner]),
            view=view_of(view_candidate, self.prepared.images[view_id].pose) if found else None,
            camera_pose=camera_pose if found else None,
            candidates=candidates[: self.options.decision.top_k],
            places=verdict.contenders if verdict.contenders is not None else place_scores,
            reason=verdict.reason,
            timings=timings,
            details={
                "shortlist": len(ids),
                "hops": self.hops,
                "voters": int((voted.votes.voter_place >= 0).sum()),
                "view_inliers": inliers[view.position],
                "evidence_inliers": max(inliers.values()),
                "verified": [
                    {
                        "image": self.prepared.images[int(ids[v.position])].name,
                        "place": self.prepared.place_names[
                            self.prepared.place_of[int(ids[v.position])]
                        ],
                        "inliers": inliers[v.position],
                        "place_score": float(scores[voted.image_place[v.position]]),
                    }
                    for v in verified
                ],
                "rival_score": voted.rival,
                "retrieval_top_similarity": float(similarity[0]) if len(similarity) else 0.0,
            },
        )

    def retrieve(self, query: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The ``k`` map images the inverted file scores highest for the unit rows
        ``query``: their ids, tf-idf similarities, and each feature's vocabulary cells."""
        tree: VocabularyTree = self.prepared.tree
        query_cells = tree.top_cells(query, max(1, self.options.voting.cells))
        words = tree.assign(query, query_cells[:, 0])
        ids, similarity = self.prepared.search.top(words, k)
        return ids, similarity, query_cells

    def _follow_map(self) -> None:
        """Read the map's metadata again and attach anew: attaching syncs shards that do not
        hold exactly the map's images (added or removed since)."""
        from visloc.store import MapStore

        with MapStore.open(self.map_data.source) as store:
            fresh = store.load_map(self.map_data.info.name, features="none", artefacts=False)
        fresh.features = self.map_data.features
        self.prepare(fresh)

    def _shortlist_size(self) -> int:
        """The shortlist: ``retrieval.shortlist`` images, at most ``max_share`` of the map."""
        retrieval = self.options.retrieval
        return min(retrieval.shortlist, max(1, int(retrieval.max_share * self.prepared.n_indexed)))

    def _answer_place(self, view_id: int, camera_pose: CameraPose | None) -> int:
        """The view's place; for places made from poses, the place whose centre is nearest
        the estimated camera pose (the view can sit just across a place boundary)."""
        if camera_pose is None or self.prepared.centres is None:
            return self.prepared.place_of[view_id]
        pose = np.asarray(camera_pose.camera_to_world, np.float64)[None]
        return int(assign_to_places(pose, self.prepared.centres, self.prepared.heading_weight)[0])

    def _verify(
        self, query: np.ndarray, features: Features, ids: np.ndarray, order: list[int]
    ) -> list[_Verified]:
        """Mutual matches and a two-view model for some shortlisted images (positions)."""
        found = self.prepared.search.verify(
            query,
            features.keypoints,
            [int(ids[position]) for position in order],
            self.prepared.verification,
        )
        return [_Verified(int(p), m) for p, m in zip(order, found, strict=True)]

    def _candidates(
        self, ids: np.ndarray, image_votes: np.ndarray, verified: list[_Verified], view: int
    ) -> list[Candidate]:
        """The shortlist ranked: the view, then by votes (the best place's images have them),
        verified images before the others."""
        checked = {v.position: v for v in verified}
        order = sorted(
            range(len(ids)),
            key=lambda k: (k != view, -image_votes[k], k not in checked, k),
        )
        out = []
        for k in order:
            image_id = int(ids[k])
            entry = checked.get(k)
            out.append(
                Candidate(
                    image_id=image_id,
                    image=self.prepared.images[image_id].name,
                    place=self.prepared.place_names[self.prepared.place_of[image_id]],
                    score=float(image_votes[k]),
                    mutual=None if entry is None else len(entry.matches.query_rows),
                    inliers=None if entry is None else int(entry.inliers.sum()),
                )
            )
        return out
