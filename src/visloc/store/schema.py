"""Tables of the map database (SQLAlchemy Core)."""

from __future__ import annotations

from sqlalchemy import (
    Column,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    MetaData,
    String,
    Table,
    Text,
    UniqueConstraint,
)

#: Bumped whenever a table changes; maps written under another version are refused.
SCHEMA_VERSION = 1

metadata = MetaData()

settings = Table(
    "visloc_settings",
    metadata,
    Column("key", String(64), primary_key=True),
    Column("value", Text, nullable=False),
)

maps = Table(
    "maps",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("name", String(200), nullable=False, unique=True),
    Column("layout", String(32), nullable=False),
    Column("source", Text, nullable=False),
    Column("created_at", String(40), nullable=False),
    Column("visloc_version", String(32), nullable=False),
    # JSON: the image and SIFT options every stored feature was made with.
    Column("feature_options", Text, nullable=False),
    # JSON: what the build reported (counts, skipped images, seconds).
    Column("summary", Text, nullable=False),
)

places = Table(
    "places",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("map_id", Integer, ForeignKey("maps.id", ondelete="CASCADE"), nullable=False),
    Column("name", String(200), nullable=False),
    Column("description", Text, nullable=False, default=""),
    # JSON: how the place was derived (e.g. its pose-cluster centre).
    Column("attributes", Text, nullable=False, default="{}"),
    UniqueConstraint("map_id", "name", name="uq_place_name"),
)

edges = Table(
    "edges",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("map_id", Integer, ForeignKey("maps.id", ondelete="CASCADE"), nullable=False),
    Column("source_id", Integer, ForeignKey("places.id", ondelete="CASCADE"), nullable=False),
    Column("target_id", Integer, ForeignKey("places.id", ondelete="CASCADE"), nullable=False),
    Column("weight", Float, nullable=False, default=1.0),
)

images = Table(
    "images",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("map_id", Integer, ForeignKey("maps.id", ondelete="CASCADE"), nullable=False),
    Column("place_id", Integer, ForeignKey("places.id", ondelete="CASCADE"), nullable=False),
    Column("name", Text, nullable=False),
    Column("path", Text, nullable=False),
    Column("content_hash", String(64), nullable=False),
    Column("sequence_index", Integer, nullable=False),
    Column("width", Integer, nullable=False),
    Column("height", Integer, nullable=False),
    Column("n_features", Integer, nullable=False),
    Column("extractor", String(32), nullable=False),
    # Raw float64 bytes: 4x4 camera-to-world, 3x3 K. NULL where unknown.
    Column("pose", LargeBinary, nullable=True),
    Column("intrinsics", LargeBinary, nullable=True),
    Index("ix_images_map", "map_id"),
)

features = Table(
    "features",
    metadata,
    Column("image_id", Integer, ForeignKey("images.id", ondelete="CASCADE"), primary_key=True),
    Column("keypoints", LargeBinary, nullable=False),
    Column("descriptors", LargeBinary, nullable=False),
    Column("points3d", LargeBinary, nullable=True),
    Column("colours", LargeBinary, nullable=True),
    # JSON: {column: {"dtype", "shape"}} for each non-NULL blob.
    Column("layout", Text, nullable=False),
)

artefacts = Table(
    "artefacts",
    metadata,
    Column("id", Integer, primary_key=True, autoincrement=True),
    Column("map_id", Integer, ForeignKey("maps.id", ondelete="CASCADE"), nullable=False),
    Column("method", String(64), nullable=False),
    Column("name", String(200), nullable=False),
    # JSON: the options that made the artefact; a method refuses one made with other options.
    Column("options", Text, nullable=False),
    Column("created_at", String(40), nullable=False),
    UniqueConstraint("map_id", "method", "name", name="uq_artefact"),
)

artefact_arrays = Table(
    "artefact_arrays",
    metadata,
    Column(
        "artefact_id", Integer, ForeignKey("artefacts.id", ondelete="CASCADE"), primary_key=True
    ),
    Column("name", String(100), primary_key=True),
    Column("dtype", String(16), nullable=False),
    Column("shape", Text, nullable=False),
    Column("data", LargeBinary, nullable=False),
)
