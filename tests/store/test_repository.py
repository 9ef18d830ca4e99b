import json
import logging
import sqlite3

import numpy as np
import pytest

from visloc.errors import DatabaseError, IncompatibleMapError, NotFoundError
from visloc.store import MapStore, has_password, masked_url
from visloc.store.arrays import decode_array, encode_array
from visloc.types import Features

FEATURE_OPTIONS = {
    "extractor": "sift",
    "image": {"max_pixels": 10, "max_side": 0},
    "sift": {"n_features": 0},
}


def _features(n: int, seed: int, with_3d: bool = False) -> Features:
    rng = np.random.default_rng(seed)
    return Features(
        keypoints=rng.normal(size=(n, 4)).astype(np.float32),
        descriptors=rng.integers(0, 256, (n, 128)).astype(np.uint8),
        points3d=rng.normal(size=(n, 3)).astype(np.float32) if with_3d else None,
        colours=rng.integers(0, 256, (n, 3)).astype(np.uint8) if with_3d else None,
    )


def _write(
    store: MapStore, name: str = "m", replace: bool = False, n_images: int = 3, n_features: int = 30
) -> None:
    with store.write_map(
        name, layout="folders", source="/data", feature_options=FEATURE_OPTIONS, replace=replace
    ) as writer:
        a = writer.add_place("kitchen", "by the sink", {"centre": [1.0, 2.0]})
        b = writer.add_place("hall")
        writer.add_edge(a, b, 2.0)
        for i in range(n_images):
            pose = np.eye(4)
            pose[:3, 3] = [i, 0.5, -1]
            writer.add_image(
                place_id=a if i % 2 == 0 else b,
                name=f"img{i}.png",
                path=f"/data/img{i}.png",
                content_hash="ab" * 32,
                sequence_index=i,
                width=640,
                height=480,
                extractor="sift",
                features=_features(n_features + i, i, with_3d=i == 0),
                pose=pose,
                intrinsics=np.diag([585.0, 585.0, 1.0]),
            )
        writer.add_artefact("m", "vocab", {"k": 3}, {"words": np.arange(6.0).reshape(3, 2)})
        writer.set_summary({"images": n_images})


def test_round_trip(db_target):
    with MapStore.open(db_target, create=True) as store:
        _write(store)
        data = store.load_map()
        info = store.map_info("m")
        artefact = store.load_artefact("m", "m", "vocab")
    assert (info.n_places, info.n_edges, info.n_images) == (2, 1, 3)
    assert info.n_features == 30 + 31 + 32
    assert info.feature_options == FEATURE_OPTIONS and info.summary == {"images": 3}
    assert [p.name for p in data.places] == ["kitchen", "hall"]
    assert data.places[0].attributes == {"centre": [1.0, 2.0]}
    assert data.edges == [(data.places[0].id, data.places[1].id, 2.0)]
    assert [data.place_name(i.place_id) for i in data.images] == ["kitchen", "hall", "kitchen"]
    for i, image in enumerate(data.images):
        expected = _features(30 + i, i, with_3d=i == 0)
        got = data.features[image.id]
        assert np.array_equal(got.keypoints, expected.keypoints)
        assert np.array_equal(got.descriptors, expected.descriptors)
        assert got.descriptors.dtype == np.uint8
        assert image.pose[0, 3] == i and image.intrinsics[0, 0] == 585.0
    assert np.array_equal(
        data.features[data.images[0].id].points3d, _features(30, 0, True).points3d
    )
    assert data.features[data.images[1].id].points3d is None
    options, arrays = artefact
    assert options == {"k": 3} and np.array_equal(arrays["words"], np.arange(6.0).reshape(3, 2))


def test_failed_build_leaves_nothing(db_target):
    with MapStore.open(db_target, create=True) as store:
        _write(store, "old")
        with (
            pytest.raises(RuntimeError),
            store.write_map(
                "new", layout="folders", source="/", feature_options=FEATURE_OPTIONS
            ) as writer,
        ):
            writer.add_place("p")
            raise RuntimeError("killed half way")
        assert [m.name for m in store.list_maps()] == ["old"]
        with (
            pytest.raises(RuntimeError),
            store.write_map(
                "old", layout="folders", source="/", feature_options=FEATURE_OPTIONS, replace=True
            ) as writer,
        ):
            writer.add_place("p")
            raise RuntimeError("killed while replacing")
        assert store.map_info("old").n_images == 3, "the old map survives a failed replace"


def test_replace_and_duplicate_names(db_target):
    with MapStore.open(db_target, create=True) as store:
        _write(store)
        with pytest.raises(IncompatibleMapError, match="already exists"):
            _write(store)
        _write(store, replace=True, n_images=1)
        assert store.map_info().n_images == 1
        _write(store, "second")
        with pytest.raises(NotFoundError, match="several maps"):
            store.load_map()
        store.delete_map("m")
        assert [m.name for m in store.list_maps()] == ["second"]


def _pages(path) -> tuple[int, int]:
    with sqlite3.connect(path) as conn:
        pages = conn.execute("PRAGMA page_count").fetchone()[0]
        free = conn.execute("PRAGMA freelist_count").fetchone()[0]
    return pages, free


def test_replacing_or_deleting_most_of_a_sqlite_file_compacts_it(tmp_path, monkeypatch):
    path = tmp_path / "maps.db"
    compactions = []
    monkeypatch.setattr(
        MapStore, "compact", lambda self, _real=MapStore.compact: compactions.append(_real(self))
    )
    with MapStore.open(str(path), create=True) as store:
        _write(store, "small")
        _write(store, "big", n_images=40, n_features=2000)
        big_pages, _ = _pages(path)
        assert compactions == []
        _write(store, "big", replace=True, n_images=8, n_features=2000)  # most freed, reused
        assert len(compactions) == 1
        pages, free = _pages(path)
        assert free == 0 and pages < big_pages / 3, "the file is rewritten without the old map"
        _write(store, "small", replace=True)  # a small share freed: no rewrite
        assert len(compactions) == 1
        assert store.map_info("small").n_images == 3 and store.map_info("big").n_images == 8
        store.delete_map("big")
        assert len(compactions) == 2


def test_compacting_a_busy_file_fails_clearly_and_loses_nothing(tmp_path):
    path = tmp_path / "maps.db"
    with MapStore.open(str(path), create=True) as store:
        _write(store)
        _write(store, "big", n_images=20, n_features=2000)
        reader = sqlite3.connect(path, timeout=0.1)
        reader.execute("BEGIN IMMEDIATE")  # another process holds the write lock
        store.engine.dispose()
        with store.engine.connect() as conn:
            conn.exec_driver_sql("PRAGMA busy_timeout=100")
        with pytest.raises(DatabaseError, match="could not compact"):
            store.compact()
        reader.rollback()
        reader.close()
        assert store.map_info("m").n_images == 3 and store.map_info("big").n_images == 20


def test_a_failed_automatic_compaction_warns_and_keeps_the_change(tmp_path, monkeypatch, caplog):
    with MapStore.open(str(tmp_path / "maps.db"), create=True) as store:
        _write(store)
        _write(store, "big", n_images=20, n_features=2000)

        def refuse(self):
            raise DatabaseError(f"could not compact {self.description}: database is locked")

        monkeypatch.setattr(MapStore, "compact", refuse)
        with caplog.at_level(logging.WARNING, logger="visloc.store.repository"):
            store.delete_map("big")
        assert "could not compact" in caplog.text and "intact" in caplog.text
        assert [m.name for m in store.list_maps()] == ["m"]


def test_compact_leaves_a_server_database_to_the_server(db_target):
    with MapStore.open(db_target, create=True) as store:
        _write(store)
        sizes = store.compact()
        if store.engine.dialect.name == "sqlite":
            assert sizes is not None and sizes[1] <= sizes[0]
        else:
            assert sizes is None
        assert store.map_info("m").n_images == 3


def test_missing_sqlite_file_is_not_created(tmp_path):
    with pytest.raises(NotFoundError, match="no map database"):
        MapStore.open(str(tmp_path / "none.db"))
    assert not (tmp_path / "none.db").exists()


def test_unknown_map_name(tmp_path):
    with MapStore.open(str(tmp_path / "x.db"), create=True) as store:
        _write(store)
        with pytest.raises(NotFoundError, match="no map named 'other'"):
            store.load_map("other")


@pytest.mark.parametrize(
    "url",
    [
        "postgresql+psycopg://nobody:secret@127.0.0.1:1/none",
        "nosuchdialect://host/db",
        "sqlite://:::",
    ],
)
def test_bad_urls_are_database_errors(url):
    with pytest.raises(DatabaseError) as caught:
        MapStore.open(url)
    assert "secret" not in str(caught.value)


def test_not_a_visloc_database(tmp_path):
    path = tmp_path / "other.db"
    sqlite3.connect(path).execute("CREATE TABLE t (x)").connection.commit()
    with pytest.raises(IncompatibleMapError, match="not a visloc map database"):
        MapStore.open(str(path))
    junk = tmp_path / "junk.db"
    junk.write_bytes(b"this is not sqlite at all" * 100)
    with pytest.raises(DatabaseError):
        MapStore.open(str(junk))


def test_other_schema_version_is_refused(db_target):
    from sqlalchemy import update

    from visloc.store import schema

    with MapStore.open(db_target, create=True) as store, store.engine.begin() as conn:
        conn.execute(update(schema.settings).values(value="999"))
    with pytest.raises(IncompatibleMapError, match="schema 999"):
        MapStore.open(db_target)


def test_array_codec():
    array = np.arange(12, dtype=">i4").reshape(3, 4)
    data, spec = encode_array(array)
    assert spec == {"dtype": "<i4", "shape": [3, 4]}
    assert np.array_equal(decode_array(data, spec), array)
    with pytest.raises(IncompatibleMapError, match="corrupt"):
        decode_array(data[:-1], spec)
    with pytest.raises(IncompatibleMapError, match="object"):
        decode_array(b"", {"dtype": "O", "shape": [0]})
    assert json.dumps(spec)


def test_stored_bytes(db_target):
    with MapStore.open(db_target, create=True) as store:
        _write(store)
        sizes = store.stored_bytes("m")
    n = 30 + 31 + 32
    assert sizes["keypoints"] == n * 4 * 4
    assert sizes["descriptors"] == n * 128
    assert sizes["points3d"] == 30 * 3 * 4 and sizes["colours"] == 30 * 3
    assert sizes["artefacts:m"] == 6 * 8


def test_database_urls_in_errors_never_show_the_password():
    assert masked_url("postgresql+psycopg://u:pw@127.0.0.1:5432/x") == (
        "postgresql+psycopg://u:***@127.0.0.1:5432/x"
    )
    # Not parseable (a port that is no number): masked all the same.
    assert masked_url("postgresql+psycopg://u:pw@127.0.0.1:notaport/x") == (
        "postgresql+psycopg://u:***@127.0.0.1:notaport/x"
    )
    assert masked_url("postgresql://u@h/x") == "postgresql://u@h/x"
    assert masked_url("/tmp/map.db") == "/tmp/map.db"
    assert has_password("postgresql://u:pw@h/x") and has_password("postgresql://u:pw@h:no/x")
    assert not has_password("postgresql://u@h/x") and not has_password("map.db")
    with pytest.raises(DatabaseError) as raised:
        MapStore.open("postgresql+psycopg://u:s3cret@127.0.0.1:notaport/x")
    assert "s3cret" not in str(raised.value) and "u:***@" in str(raised.value)
