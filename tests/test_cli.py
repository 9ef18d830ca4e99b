"""The command line, run as a real subprocess: results, and bad input giving clean errors."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from tests.io.test_images import huge_png_header
from tests.subprocess_probe import fresh_python
from tests.synthetic import (
    random_homography,
    textured_scene,
    warped_view,
    write_image,
    write_places,
)


def visloc(
    *args: str, cwd: Path | None = None, env: dict[str, str] | None = None
) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "visloc", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        env=None if env is None else {**os.environ, **env},
    )


def assert_clean_failure(run: subprocess.CompletedProcess[str], code: int, text: str) -> None:
    assert run.returncode == code, (run.returncode, run.stdout, run.stderr)
    assert "Traceback" not in run.stderr + run.stdout
    lines = [line for line in run.stderr.splitlines() if line.strip()]
    assert len(lines) == 1, run.stderr
    assert lines[0].startswith("error:") and text in lines[0], lines[0]


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli")
    write_places(root / "data", n_places=3, views=3)
    db = root / "map.db"
    run = visloc("map", "build", str(root / "data"), "--db", str(db), "--name", "rooms", "--json")
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert summary["places"] == 3 and summary["images"] == 9
    return root, db


def test_locate_json(built):
    root, db = built
    scene = textured_scene(101)
    query = write_image(root / "q.jpg", warped_view(scene, random_homography(5, scene.shape[:2])))
    for method, ranked in (("thesis-sift", 5), ("visloc", 4)):  # visloc: half of 9 images
        run = visloc("locate", str(query), "--db", str(db), "--method", method, "--json")
        assert run.returncode == 0, run.stderr
        result = json.loads(run.stdout)
        assert result["status"] == "localized" and result["place"] == "room-1"
        assert result["method"] == method and len(result["candidates"]) == ranked
        assert result["view"]["place"] == "room-1" and result["schema"].startswith("visloc.")
    readable = visloc("locate", str(query), "--db", str(db))
    assert readable.returncode == 0 and "room-1" in readable.stdout


def test_map_info(built):
    _, db = built
    run = visloc("map", "info", "--db", str(db), "--json")
    assert run.returncode == 0
    (info,) = json.loads(run.stdout)
    assert info["name"] == "rooms" and info["n_images"] == 9
    # Into a pipe (no terminal, no COLUMNS) the table is as wide as its cells, none cut.
    plain = {k: v for k, v in os.environ.items() if k != "COLUMNS"}
    table = subprocess.run(
        [sys.executable, "-m", "visloc", "map", "info", "--db", str(db)],
        capture_output=True, text=True, timeout=300, env=plain, check=True,
    ).stdout  # fmt: skip
    row = next(line for line in table.splitlines() if "rooms" in line)
    assert info["created_at"] in row and "…" not in table


def test_map_compact_after_a_delete_and_on_request(built, tmp_path):
    root, db = built
    copy = tmp_path / "map.db"
    copy.write_bytes(db.read_bytes())
    args = ("--db", str(copy))
    run = visloc("map", "build", str(root / "data"), *args, "--name", "again", "--json")
    assert run.returncode == 0, run.stderr
    grown = copy.stat().st_size
    run = visloc("map", "delete", "again", *args)  # half of the file freed: compacted at once
    assert run.returncode == 0 and run.stderr == "", run.stderr
    assert copy.stat().st_size < 0.75 * grown
    run = visloc("map", "compact", *args, "--json")
    assert run.returncode == 0, run.stderr
    sizes = json.loads(run.stdout)
    assert sizes["compacted"] and sizes["bytes_after"] == copy.stat().st_size
    assert_clean_failure(visloc("map", "compact", "--db", str(tmp_path / "no.db")), 4, "no map")


def test_eval_loo_writes_tables_plots_and_report(built, tmp_path):
    _, db = built
    run = visloc("eval", "loo", "--db", str(db), "--report", str(tmp_path), "--json")
    assert run.returncode == 0, run.stderr
    metrics = json.loads(run.stdout)
    assert set(metrics["scores"]) == {"sum", "max", "2min"}
    assert metrics["scores"]["2min"]["accuracy"] == 1.0
    for name in ("loo_roc.png", "loo_accuracy.png", "report.html", "metrics.json"):
        assert (tmp_path / name).stat().st_size > 0
    assert "data:image/png;base64," in (tmp_path / "report.html").read_text()


def test_rebuild_needs_replace(built):
    root, db = built
    run = visloc("map", "build", str(root / "data"), "--db", str(db), "--name", "rooms")
    assert_clean_failure(run, 6, "already exists")


def test_bad_query_images(built, tmp_path):
    _, db = built
    cases = {
        "empty.jpg": (b"", 3, "empty file"),
        "text.png": (b"just some words", 3, "not an image"),
        "cut.jpg": (None, 3, "corrupt or truncated"),
        "huge.png": (huge_png_header(200_000, 200_000), 3, "exceeds the limit"),
    }
    jpeg = tmp_path / "full.jpg"
    write_image(jpeg, textured_scene(3))
    for name, (data, code, text) in cases.items():
        path = tmp_path / name
        path.write_bytes(data if data is not None else jpeg.read_bytes()[:400])
        assert_clean_failure(visloc("locate", str(path), "--db", str(db)), code, text)
    assert_clean_failure(
        visloc("locate", str(tmp_path / "missing.jpg"), "--db", str(db)), 4, "no image file"
    )


def test_query_without_features_exits_8(built, tmp_path):
    _, db = built
    flat = write_image(tmp_path / "flat.png", np.full((240, 320, 3), 200, np.uint8))
    run = visloc("locate", str(flat), "--db", str(db), "--json")
    assert run.returncode == 8
    assert json.loads(run.stdout)["status"] == "insufficient_features"
    assert "Traceback" not in run.stderr


def test_missing_map_and_bad_databases(tmp_path, built):
    root, _ = built
    query = str(root / "data" / "room-0" / "view-0.png")
    assert_clean_failure(
        visloc("locate", query, "--db", str(tmp_path / "none.db")), 4, "no map database"
    )
    assert not (tmp_path / "none.db").exists()
    assert_clean_failure(
        visloc("locate", query, "--db", "postgresql+psycopg://u:pw@127.0.0.1:1/x"),
        5,
        "cannot use database",
    )
    assert_clean_failure(visloc("locate", query, "--db", "bogus://x/y"), 5, "unsupported")
    # A password never reaches an error, also in a URL that does not parse.
    for url in (
        "postgresql+psycopg://u:pw-9f3@127.0.0.1:notaport/x",
        "postgresql+psycopg://u:pw-9f3@127.0.0.1:1/x",
    ):
        run = visloc("map", "info", "--db", url)
        assert run.returncode == 5 and "pw-9f3" not in run.stderr and "u:***@" in run.stderr


def test_the_database_can_come_from_the_environment(built):
    _, db = built
    run = visloc("map", "info", "--json", env={"VISLOC_DB": str(db)})
    assert run.returncode == 0 and json.loads(run.stdout)[0]["name"] == "rooms"


def test_ctrl_c_exits_130_with_one_line_and_keeps_nothing(tmp_path):
    write_places(tmp_path / "data", n_places=8, views=8)
    db = tmp_path / "map.db"
    process = subprocess.Popen(
        [sys.executable, "-m", "visloc", "map", "build", str(tmp_path / "data"), "--db", str(db)],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        # A shell's background job would ignore SIGINT; this one gets it as from a terminal.
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.monotonic() + 120
    while not db.exists() and time.monotonic() < deadline and process.poll() is None:
        time.sleep(0.05)
    time.sleep(1.0)  # inside the build
    process.send_signal(signal.SIGINT)
    _, stderr = process.communicate(timeout=120)
    assert process.returncode == 130, stderr
    assert "Traceback" not in stderr and "interrupted" in stderr.strip().splitlines()[-1]
    info = visloc("map", "info", "--db", str(db), "--json")
    assert info.returncode != 0 or json.loads(info.stdout) == []


def test_bad_datasets(tmp_path):
    db = str(tmp_path / "m.db")
    (tmp_path / "data" / "empty-room").mkdir(parents=True)
    write_places(tmp_path / "data", n_places=1, views=1)
    assert_clean_failure(
        visloc("map", "build", str(tmp_path / "data"), "--db", db), 7, "holds no images"
    )
    assert_clean_failure(
        visloc("map", "build", str(tmp_path / "nowhere"), "--db", db), 4, "no dataset folder"
    )
    assert_clean_failure(
        visloc("map", "build", str(tmp_path / "data"), "--db", db, "--layout", "weird"),
        2,  # a bad option (the README's table), not a bad dataset
        "unknown layout",
    )


def test_bad_options(built):
    root, db = built
    query = str(root / "data" / "room-0" / "view-0.png")
    assert_clean_failure(
        visloc("locate", query, "--db", str(db), "--method", "nope"), 2, "unknown method"
    )
    assert_clean_failure(
        visloc("locate", query, "--db", str(db), "--set", "matching.x=1"), 2, "unknown option"
    )
    usage = visloc("locate")
    assert usage.returncode == 2 and "Traceback" not in usage.stderr


def test_map_from_unknown_settings_is_refused(tmp_path, built):
    import shutil

    from sqlalchemy import update

    from visloc.store import MapStore, schema

    root, db = built
    copy = tmp_path / "copy.db"
    shutil.copy(db, copy)
    with MapStore.open(str(copy)) as store, store.engine.begin() as conn:
        conn.execute(
            update(schema.maps).values(
                feature_options='{"image": {"max_side": 0, "warp": 1}, "sift": {}}'
            )
        )
    query = str(root / "data" / "room-0" / "view-0.png")
    assert_clean_failure(visloc("locate", query, "--db", str(copy)), 6, "rebuild the map")


def test_a_map_of_another_local_feature_is_built_and_located(tmp_path):
    write_places(tmp_path / "data", n_places=3, views=3)
    db, data = str(tmp_path / "orb.db"), str(tmp_path / "data")
    chosen = ["--set", "features.extractor=orb-teblid"]
    built = visloc("map", "build", data, "--db", db, "--name", "orb", *chosen, "--json")
    assert built.returncode == 0, built.stderr
    scene = textured_scene(101)
    query = write_image(
        tmp_path / "q.jpg", warped_view(scene, random_homography(5, scene.shape[:2]))
    )
    located = visloc("locate", str(query), "--db", db, "--json")
    assert located.returncode == 0, located.stderr
    assert json.loads(located.stdout)["place"] == "room-1"
    info = visloc("map", "info", "--db", db, "--json")
    assert json.loads(info.stdout)[0]["feature_options"]["extractor"] == "orb-teblid"
    evaluated = visloc(
        "eval", "queries", "--db", db, "--queries", str(tmp_path / "data"), "--layout", "folders",
        "--method", "visloc", "--report", str(tmp_path / "r"), "--json",
    )  # fmt: skip
    assert evaluated.returncode == 0, evaluated.stderr
    assert json.loads(evaluated.stdout)["methods"]["visloc"]["recall_at_1"] == 1.0
    assert_clean_failure(
        visloc("locate", str(query), "--db", db, "--method", "thesis-sift"),
        6,
        "method 'thesis-sift' works with 'sift' features only",
    )
    other = ["--db", str(tmp_path / "other.db"), "--name", "x"]
    assert_clean_failure(
        visloc("map", "build", data, *other, "--set", "features.extractor=surf"),
        2,
        "unknown local feature 'surf'",
    )
    assert_clean_failure(
        visloc("map", "build", data, *other, "--method", "hierarchical", *chosen),
        6,
        "method 'hierarchical' works with 'sift' features only",
    )


def test_hierarchical_build_and_locate(tmp_path):
    data = tmp_path / "seq"
    for room in range(2):
        scene = textured_scene(100 + room)
        for v in range(3):
            view = warped_view(scene, random_homography(1000 * room + v, scene.shape[:2]))
            write_image(data / f"{3 * room + v:03d}.png", view)
    db = str(tmp_path / "m.db")
    run = visloc(
        "map",
        "build",
        str(data),
        "--layout",
        "sequence",
        "--db",
        db,
        "--method",
        "hierarchical",
        "--set",
        "vocabulary.max_words=150",
        "--set",
        "vocabulary.global_max_words=300",
        "--json",
    )
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    # Every map gets the default's index; --method adds the hierarchical one.
    assert summary["method"] == "visloc, hierarchical" and summary["places"] == 2
    scene = textured_scene(101)
    query = write_image(tmp_path / "q.png", warped_view(scene, random_homography(9, (240, 320))))
    run = visloc("locate", str(query), "--db", db, "--method", "hierarchical", "--json")
    assert run.returncode == 0, run.stderr
    result = json.loads(run.stdout)
    assert result["status"] == "localized"
    assert result["view"]["image"] in {"003.png", "004.png", "005.png"}
    assert result["details"]["places"][0]["place"] == result["place"]
    bad = visloc(
        "map",
        "build",
        str(data),
        "--layout",
        "sequence",
        "--db",
        db,
        "--name",
        "x",
        "--method",
        "hierarchical",
        "--set",
        "vocabulary.nope=1",
    )
    assert_clean_failure(bad, 2, "unknown option")
    plain = visloc("map", "build", str(data), "--layout", "sequence", "--db", db, "--name", "p")
    assert plain.returncode == 0
    refused = visloc("locate", str(query), "--db", db, "--map", "p", "--method", "hierarchical")
    assert_clean_failure(refused, 6, "no hierarchical index")


def test_compact_build_locate_and_study(tmp_path):
    write_places(tmp_path / "data", n_places=2, views=3)
    db = str(tmp_path / "m.db")
    run = visloc(
        "map",
        "build",
        str(tmp_path / "data"),
        "--db",
        db,
        "--method",
        "compact-topological",
        "--set",
        "n_categories=40",
        "--json",
    )
    assert run.returncode == 0, run.stderr
    assert json.loads(run.stdout)["artefacts"] == 2  # the default's index and the compact one
    scene = textured_scene(101)
    query = write_image(
        tmp_path / "q" / "q.png", warped_view(scene, random_homography(4, scene.shape[:2]))
    )
    for extra in ([], ["--codebook"]):
        run = visloc(
            "locate", str(query), "--db", db, "--method", "compact-topological", "--json", *extra
        )
        assert run.returncode == 0, run.stderr
        assert json.loads(run.stdout)["place"] == "room-1"
    truth = tmp_path / "truth.csv"
    truth.write_text("query,matching_refs\nq.png,room-1/view-0.png room-1/view-1.png\n")
    run = visloc(
        "eval",
        "compact",
        "--db",
        db,
        "--queries",
        str(tmp_path / "q"),
        "--truth",
        str(truth),
        "--psis",
        "20,40",
        "--eliminate",
        "0.5",
        "--report",
        str(tmp_path / "r"),
        "--json",
    )
    assert run.returncode == 0, run.stderr
    variants = json.loads(run.stdout)["variants"]
    assert [v["variant"] for v in variants][:2] == ["plain SIFT", "outlier removal"]
    assert (tmp_path / "r" / "report.html").is_file()
    assert_clean_failure(
        visloc(
            "eval",
            "compact",
            "--db",
            db,
            "--queries",
            str(tmp_path / "q"),
            "--truth",
            str(truth),
            "--eliminate",
            "1.5",
        ),
        2,
        "--eliminate",
    )


def test_asift_3d_needs_a_3d_map(built):
    root, db = built
    query = str(root / "data" / "room-0" / "view-0.png")
    assert_clean_failure(
        visloc("locate", query, "--db", str(db), "--method", "asift-3d"), 6, "no 3-D points"
    )


def test_map3d_study_needs_a_posed_rgbd_map(built):
    root, db = built
    assert_clean_failure(
        visloc("eval", "map3d", str(root / "data"), "--db", str(db)), 7, "no poses"
    )


def test_locate_refuses_a_non_positive_focal_length(built):
    root, db = built
    query = str(root / "data" / "room-0" / "view-0.png")
    assert_clean_failure(
        visloc("locate", query, "--db", str(db), "--focal", "-5"),
        2,
        "--focal must be a positive number",
    )


def test_eval_queries_with_a_truth_csv(built, tmp_path):
    _, db = built
    queries = tmp_path / "queries"
    rows = ["query,matching_refs"]
    for p in range(3):
        scene = textured_scene(100 + p)
        write_image(
            queries / f"q{p}.png", warped_view(scene, random_homography(77 + p, scene.shape[:2]))
        )
        rows.append(f"q{p}.png,room-{p}/view-0.png room-{p}/view-1.png room-{p}/view-2.png")
    (tmp_path / "truth.csv").write_text("\n".join(rows) + "\n")
    run = visloc(
        "eval",
        "queries",
        "--queries",
        str(queries),
        "--truth",
        str(tmp_path / "truth.csv"),
        "--db",
        str(db),
        "--method",
        "visloc",
        "--report",
        str(tmp_path / "r"),
        "--json",
    )
    assert run.returncode == 0, run.stderr
    metrics = json.loads(run.stdout)["methods"]["visloc"]
    assert metrics["queries"] == 3 and metrics["recall_at_5"] == 1.0
    assert (tmp_path / "r" / "report.html").is_file()
    # One row per query for other tools (no poses on a folders map: empty pose files).
    lines = (tmp_path / "r" / "visloc" / "queries.jsonl").read_text().splitlines()
    assert sorted(json.loads(line)["query"] for line in lines) == ["q0.png", "q1.png", "q2.png"]
    assert (tmp_path / "r" / "visloc" / "poses.tum").is_file()
    located = visloc(
        "locate", str(queries / "q1.png"), "--db", str(db), "--poses-out", str(tmp_path / "one")
    )
    assert located.returncode == 0, located.stderr
    assert json.loads((tmp_path / "one" / "queries.jsonl").read_text())["place"] == "room-1"


def test_map_build_refuses_an_unknown_executor(built, tmp_path):
    root, _ = built
    run = visloc(
        "map", "build", str(root / "data"), "--db", str(tmp_path / "x.db"), "--executor", "spark"
    )
    assert_clean_failure(run, 2, "--executor must be 'local' or 'ray'")
    assert not (tmp_path / "x.db").exists()  # refused before the database is touched


def test_writing_to_a_read_only_database_exits_5(built, tmp_path):
    root, db = built
    copy = tmp_path / "copy.db"
    copy.write_bytes(db.read_bytes())
    url = f"sqlite:///file:{copy}?mode=ro&uri=true"
    run = visloc("map", "build", str(root / "data"), "--db", url, "--name", "other")
    assert run.returncode == 5, run.stderr
    assert "Traceback" not in run.stderr
    assert run.stderr.strip().splitlines()[-1].startswith("error: cannot write to")
    assert "readonly" in run.stderr
    # Nothing landed: the copy still holds the one map.
    listed = visloc("map", "info", "--db", str(copy), "--json")
    assert [m["name"] for m in json.loads(listed.stdout)] == ["rooms"]


def test_serve_on_a_port_in_use_exits_9(built):
    import socket

    _, db = built
    with socket.create_server(("127.0.0.1", 0)) as taken:
        port = taken.getsockname()[1]
        run = visloc("serve", "--db", str(db), "--port", str(port))
    assert run.returncode == 9, run.stderr
    assert "cannot listen on" in run.stderr.strip().splitlines()[-1]
    assert "Traceback" not in run.stderr and "serving" not in run.stderr


def test_serve_refuses_upload_limits_out_of_range(built):
    _, db = built
    for value in ("nan", "0.005", "2000"):
        run = visloc("serve", "--db", str(db), "--max-upload-mb", value)
        assert_clean_failure(run, 2, "--max-upload-mb must be 0.01-1024")


def test_serve_on_a_cluster_needs_a_method_with_an_executor(built):
    _, db = built
    serve = ["serve", "--db", str(db), "--executor", "ray"]
    assert_clean_failure(
        visloc(*serve, "--method", "hierarchical"), 2, "method 'hierarchical' does not run on a"
    )
    assert_clean_failure(
        visloc(*serve, "--method", "asift-3d", "--shards", "2"),
        2,
        "method 'asift-3d' does not search a map in shards",
    )


def test_a_huge_file_is_refused_before_it_is_read(built, tmp_path):
    _, db = built
    sparse = tmp_path / "huge.jpg"
    with sparse.open("wb") as handle:
        handle.truncate(2**30)  # 1 GiB of nothing on disk
    assert_clean_failure(visloc("locate", str(sparse), "--db", str(db)), 3, "exceeds the limit")


def test_export_needs_poses(built, tmp_path):
    _, db = built
    run = visloc("map", "export", "--db", str(db), "--colmap", str(tmp_path / "model"))
    assert_clean_failure(run, 7, "no poses to export")


def test_the_place_graph_is_shown_and_exported(built, tmp_path):
    _, db = built
    run = visloc("map", "export", "--db", str(db), "--graph", str(tmp_path / "g" / "places.json"))
    assert run.returncode == 0, run.stderr
    graph = json.loads((tmp_path / "g" / "places.json").read_text())
    assert graph["schema"] == "visloc.places/1" and graph["map"] == "rooms"
    assert [(p["name"], p["images"]) for p in graph["places"]] == [
        ("room-0", 3), ("room-1", 3), ("room-2", 3),
    ]  # fmt: skip
    # Each room numbers its own views from 0: no order of capture joins them.
    assert graph["edges"] == [] and graph["edges_by"]["capture_order"] == 0
    shown = visloc("map", "info", "--db", str(db), "--map", "rooms")
    assert shown.returncode == 0 and "from" in shown.stdout and "neighbour" in shown.stdout
    assert_clean_failure(visloc("map", "export", "--db", str(db)), 2, "say what to export")
    no_poses = visloc("map", "export", "--db", str(db), "--tum", str(tmp_path / "m.tum"))
    assert_clean_failure(no_poses, 7, "no camera poses")
    (tmp_path / "a-file").write_text("")
    unwritable = str(tmp_path / "a-file" / "places.json")  # its folder is a file
    failed = visloc("map", "export", "--db", str(db), "--graph", unwritable)
    assert_clean_failure(failed, 4, "a-file")
    assert "internal error" not in failed.stderr


def test_a_csv_index_names_the_map_images(built, tmp_path):
    root, _ = built
    rows = ["image,place,split"]
    for p in range(3):
        for v in range(3):
            rows.append(f"{root / 'data' / f'room-{p}' / f'view-{v}.png'},level-{p},map")
    (tmp_path / "list.csv").write_text("\n".join(rows) + "\n")
    run = visloc(
        "map", "build", str(tmp_path), "--layout", "csv", "--index", "list.csv",
        "--db", str(tmp_path / "m.db"), "--no-image-index", "--json",
    )  # fmt: skip
    assert run.returncode == 0, run.stderr
    summary = json.loads(run.stdout)
    assert (summary["places"], summary["images"], summary["artefacts"]) == (3, 9, 0)


def test_the_command_line_does_not_import_what_only_some_steps_need():
    # Every command pays its imports before it starts: these four take ~2 s together, and
    # only pose clustering, colour segmentation, calibration or pose refinement and COLMAP
    # export use them.
    slow = ["sklearn", "skimage", "scipy.optimize", "scipy.spatial"]
    probe = f"import sys, visloc.cli; print([m for m in {slow!r} if m in sys.modules])"
    assert fresh_python(probe) == "[]"


def test_exit_codes_are_the_documented_ones(tmp_path):
    """A database that cannot be created is 5, an option out of range 2, a missing query
    folder 4 (before any other flag it needs); nothing is created by any of them."""
    rooms = tmp_path / "rooms"
    write_places(rooms, 2, 2)
    assert_clean_failure(visloc("map", "build", str(rooms), "--db", "/proc/none/x.db"), 5, "")
    built = tmp_path / "rooms.db"
    assert visloc("map", "build", str(rooms), "--db", str(built)).returncode == 0
    scene = tmp_path / "scene"
    (scene / "frames").mkdir(parents=True)
    (scene / "camera-intrinsics.txt").write_text("585 0 320\n0 585 240\n0 0 1\n")
    db = tmp_path / "map.db"
    args = ["map", "build", str(scene), "--layout", "7scenes", "--focal", "0", "--db", str(db)]
    assert_clean_failure(visloc(*args), 2, "--focal must be positive")
    assert not db.exists()
    args = ["eval", "queries", "--db", str(built), "--layout", "sequence"]
    args += ["--queries", str(tmp_path / "nonexistent")]
    assert_clean_failure(visloc(*args), 4, "nonexistent")
