"""The annotation store, on SQLite and PostgreSQL: what a labeler, a reviewer or a pre-label job would notice."""

from __future__ import annotations

import hashlib
import threading
import time
import zlib
from concurrent.futures import ThreadPoolExecutor

import cv2
import numpy as np
import pytest

from annotations.images import ImageRejected, inspect_image
from annotations.schemas import (
    JobStatus,
    PredictedRow,
    PredictResponse,
    PrelabelRequest,
    ProjectCreate,
    Role,
    Row,
    RowSource,
    Status,
)
from annotations.store import Duplicate, JobBusy, NotFound, Store, VersionConflict

HUMAN, EDITED, MODEL = RowSource.human, RowSource.edited, RowSource.model


@pytest.fixture
def store(db_url, tmp_path):
    store = Store(db_url, tmp_path / "images")
    yield store
    store.close()


def image_bytes(width: int = 64, height: int = 48, seed: int = 0, ext: str = ".png") -> bytes:
    """A small noisy image (a different one per seed), encoded by OpenCV."""
    array = np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)  # (H, W, 3) BGR
    ok, encoded = cv2.imencode(ext, array)
    assert ok
    return encoded.tobytes()


def row(rid: str, source: RowSource = HUMAN, x: float = 10.0) -> Row:
    return Row(id=rid, points=[[x, 40.0], [x + 5, 5.0]], u=[0.1, x / 64], v=[-0.7, 0.8], source=source,
               score=None if source == HUMAN else 0.9)


def add_images(store: Store, pid: int, count: int, first_seed: int = 0) -> list[int]:
    return [store.add_image(pid, f"{i}.png", image_bytes(seed=first_seed + i)).id for i in range(count)]


def table_count(store: Store, table: str) -> int:
    with store.engine.connect() as connection:
        return connection.exec_driver_sql(f"SELECT count(*) FROM {table}").scalar_one()


def stored_files(store: Store) -> list[str]:
    return sorted(p.name for p in store.files.root.rglob("*") if p.is_file())


def together(count: int, work):
    """Run work(i) for i < count in as many threads, all released at once; the results (or exceptions)."""
    barrier = threading.Barrier(count)

    def run(i):
        barrier.wait()
        try:
            return work(i)
        except Exception as error:
            return error

    with ThreadPoolExecutor(count) as pool:
        return list(pool.map(run, range(count)))


def test_kind(store, db_url):
    assert store.kind == db_url.split(":")[0].split("+")[0]


# ------------------------------------------------------------------------------------------------
# Images


def test_png_and_jpeg_are_stored_with_their_size(store):
    pid = store.create_project(ProjectCreate(name="field")).id
    png, jpeg = image_bytes(64, 48, ext=".png"), image_bytes(80, 60, ext=".jpg")
    a, b = store.add_image(pid, "a.png", png), store.add_image(pid, "b.jpg", jpeg)
    assert (a.width, a.height) == (64, 48)
    assert a.size_bytes == len(png)
    assert a.sha256 == hashlib.sha256(png).hexdigest()
    assert (b.width, b.height) == (80, 60)
    assert a.status == Status.unlabeled
    assert a.version == 0
    assert a.filename == "a.png"
    assert a.held_by is None
    assert store.image_file(a.id).read_bytes() == png
    assert store.image_file(b.id).suffix == ".jpg"
    assert store.get_image(b.id) == b


def test_same_bytes_twice_are_one_image(store):
    first = store.create_project(ProjectCreate(name="first")).id
    second = store.create_project(ProjectCreate(name="second")).id
    data = image_bytes()
    a = store.add_image(first, "a.png", data)
    assert store.add_image(first, "again.png", data) == a
    assert store.list_images(first).total == 1
    other = store.add_image(second, "a.png", data)  # another project: its own image, the same file
    assert other.id != a.id
    assert store.image_file(other.id) == store.image_file(a.id)
    assert len(stored_files(store)) == 1


def crafted_png(width: int, height: int) -> bytes:
    """A valid-looking PNG whose IHDR claims width x height, with a few bytes of pixel data."""
    def chunk(kind: bytes, body: bytes) -> bytes:
        return len(body).to_bytes(4, "big") + kind + body + zlib.crc32(kind + body).to_bytes(4, "big")

    ihdr = width.to_bytes(4, "big") + height.to_bytes(4, "big") + bytes([8, 2, 0, 0, 0])
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(b"\0" * 64)) + chunk(b"IEND", b"")


def crafted_jpeg(width: int, height: int) -> bytes:
    """A real small JPEG whose frame header (SOF0) is edited to claim width x height."""
    data = bytearray(image_bytes(16, 16, ext=".jpg"))
    sof = data.index(b"\xff\xc0")
    data[sof + 5:sof + 9] = height.to_bytes(2, "big") + width.to_bytes(2, "big")
    return bytes(data)


BAD_UPLOADS = {
    "text": (lambda: b"field,row\n1,2\n", "not an image (PNG, JPEG, BMP, TIFF or WebP expected)"),
    "truncated PNG": (lambda: image_bytes()[:-30], "truncated PNG"),
    "truncated JPEG": (lambda: image_bytes(ext=".jpg")[:400], "truncated JPEG"),
    "PNG bomb": (lambda: crafted_png(20000, 20000), "image is 20000x20000 = 400 M pixels, the limit is 40 M"),
    "JPEG bomb": (lambda: crafted_jpeg(20000, 20000), "image is 20000x20000 = 400 M pixels, the limit is 40 M"),
    "too many bytes": (lambda: image_bytes() + b"\0" * (60 * 2**20), "upload is 60.0 MB, the limit is 50 MB"),
}


@pytest.mark.parametrize("case", BAD_UPLOADS)
def test_bad_upload_is_rejected_with_a_reason(case, monkeypatch):
    make, reason = BAD_UPLOADS[case]
    data = make()
    if "bomb" in case or "bytes" in case:  # refused from the header: nothing may be decoded
        monkeypatch.setattr(cv2, "imdecode", lambda *a: pytest.fail("decoded an image it should have refused"))
    with pytest.raises(ImageRejected) as caught:
        inspect_image(data)
    assert caught.value.field == "file"
    assert caught.value.reason.startswith(reason)


@pytest.mark.parametrize("ext", [".bmp", ".tif", ".webp", ".jpg"])
@pytest.mark.parametrize("params", [[], [cv2.IMWRITE_WEBP_QUALITY, 80], [cv2.IMWRITE_JPEG_PROGRESSIVE, 1]])
def test_other_formats_are_accepted(ext, params):
    ok, encoded = cv2.imencode(ext, np.zeros((48, 65, 3), np.uint8), params)  # WebP 80: lossy, else lossless
    info = inspect_image(encoded.tobytes())
    assert (info.width, info.height) == (65, 48)
    assert info.extension == ext
    assert info.size_bytes == encoded.size


def test_image_limits_are_the_callers():
    info = inspect_image(image_bytes(64, 48))
    assert (info.width, info.height) == (64, 48)
    assert info.extension == ".png"
    with pytest.raises(ImageRejected, match="64x48 = 0.00307 M pixels, the limit is 0.003 M"):
        inspect_image(image_bytes(64, 48), max_pixels=3000)


def test_rejected_upload_stores_nothing(store):
    pid = store.create_project(ProjectCreate(name="field")).id
    for case, (make, reason) in BAD_UPLOADS.items():
        with pytest.raises(ImageRejected, match=reason.split(" (")[0]):
            store.add_image(pid, f"{case}.png", make())
    assert store.list_images(pid).total == 0
    assert table_count(store, "images") == 0
    assert stored_files(store) == []
    with pytest.raises(NotFound, match="project 99 does not exist"):
        store.add_image(99, "a.png", image_bytes())


# ------------------------------------------------------------------------------------------------
# Annotations


def test_stale_base_version_is_a_conflict_and_stores_nothing(store):
    iid = add_images(store, store.create_project(ProjectCreate(name="field")).id, 1)[0]
    assert store.get_annotation(iid).model_dump(exclude={"image_id"}) == {
        "version": 0, "status": Status.unlabeled, "rows": [], "updated_by": None, "updated_at": None,
        "comment": None, "seconds_spent": None, "model_version": None, "pins": []}
    alice = [row("a1"), row("a2", EDITED, x=30)]
    saved = store.save_annotation(iid, 0, alice, Status.in_progress, "alice", comment="first pass", seconds_spent=12.5)
    assert saved.version == 1
    assert saved.rows == alice
    assert saved.updated_by == "alice"
    with pytest.raises(VersionConflict) as caught:
        store.save_annotation(iid, 0, [row("b1")], Status.submitted, "bob")
    assert caught.value.current == saved == store.get_annotation(iid)
    assert [r.version for r in store.history(iid)] == [1]
    assert store.get_image(iid).status == Status.in_progress
    with pytest.raises(NotFound, match="image 99 does not exist"):
        store.save_annotation(99, 0, [], Status.in_progress, "bob")


def test_two_saves_on_one_base_exactly_one_wins(store):
    iid = add_images(store, store.create_project(ProjectCreate(name="field")).id, 1)[0]
    store.save_annotation(iid, 0, [row("base")], Status.in_progress, "alice")
    users = ["alice", "bob", "carol", "dave"]
    results = together(4, lambda i: store.save_annotation(iid, 1, [row(users[i])], Status.submitted, users[i]))
    winners = [r for r in results if not isinstance(r, Exception)]
    assert len(winners) == 1, results
    # Every loser is told of the conflict, with the winner's annotation as the current one.
    assert [r for r in results if r is not winners[0]
            and not (isinstance(r, VersionConflict) and r.current == winners[0])] == []
    assert [(r.version, r.updated_by) for r in store.history(iid)] == [(2, winners[0].updated_by), (1, "alice")]
    assert store.get_annotation(iid).rows == winners[0].rows


def test_every_revision_is_kept(store):
    iid = add_images(store, store.create_project(ProjectCreate(name="field")).id, 1)[0]
    versions = [[row("a")], [row("a"), row("b")], []]
    for base, rows in enumerate(versions):
        store.save_annotation(iid, base, rows, Status.in_progress, "alice", comment=f"pass {base}", seconds_spent=base)
    history = store.history(iid)
    assert [(r.version, r.row_count, r.comment, r.seconds_spent) for r in history] == [
        (3, 0, "pass 2", 2.0), (2, 2, "pass 1", 1.0), (1, 1, "pass 0", 0.0)]
    assert history[0].updated_at >= history[-1].updated_at
    assert history[0].updated_at.utcoffset().total_seconds() == 0
    assert store.get_revision(iid, 2).rows == versions[1]
    assert store.get_revision(iid, 1).rows == versions[0]
    assert store.get_annotation(iid).version == 3
    with pytest.raises(NotFound, match=f"image {iid} has no version 4"):
        store.get_revision(iid, 4)


def test_project_counts_and_image_pages(store):
    pid = store.create_project(ProjectCreate(name="field", description="maize, June")).id
    ids = add_images(store, pid, 5)
    store.save_annotation(ids[1], 0, [row("a")], Status.in_progress, "alice")
    store.save_annotation(ids[2], 0, [row("a")], Status.submitted, "alice")
    store.save_annotation(ids[3], 0, [row("a")], Status.submitted, "bob")
    project = store.get_project(pid)
    assert project.name == "field"
    assert project.description == "maize, June"
    assert project.image_count == 5
    assert project.counts == {Status.unlabeled: 2, Status.prelabeled: 0, Status.in_progress: 1, Status.submitted: 2,
                              Status.reviewed: 0, Status.rejected: 0}
    assert store.list_projects() == [project]
    page = store.list_images(pid, limit=2, offset=1)
    assert page.total == 5
    assert [i.id for i in page.items] == ids[1:3]
    submitted = store.list_images(pid, status=Status.submitted)
    assert submitted.total == 2
    assert [i.id for i in submitted.items] == ids[2:4]
    with pytest.raises(Duplicate, match="project 'field' already exists"):
        store.create_project(ProjectCreate(name="field"))
    with pytest.raises(NotFound, match="project 99 does not exist"):
        store.get_project(99)


# ------------------------------------------------------------------------------------------------
# Next image and holds


def test_next_image_never_hands_one_image_to_two_users(store):
    pid = store.create_project(ProjectCreate(name="field")).id
    ids = add_images(store, pid, 6)
    got = together(8, lambda i: store.next_image(pid, f"user{i}", [Status.unlabeled]))
    assert not [g for g in got if isinstance(g, Exception)], got
    handed = sorted(g.id for g in got if g is not None)
    assert handed == ids
    assert got.count(None) == 2
    assert {store.get_image(g.id).held_by for g in got if g is not None} == {f"user{i}" for i in range(8)} - {
        f"user{i}" for i, g in enumerate(got) if g is None}


def test_a_held_image_is_skipped_until_the_hold_ends(store):
    pid = store.create_project(ProjectCreate(name="field")).id
    first, second, third = add_images(store, pid, 3)
    todo = [Status.unlabeled, Status.prelabeled]
    assert store.next_image(pid, "alice", todo, hold_seconds=1.0).id == first
    assert store.get_image(first).held_by == "alice"
    assert store.next_image(pid, "alice", todo, hold_seconds=1.0).id == first  # her own hold: the same image
    assert store.next_image(pid, "bob", todo).id == second
    time.sleep(1.05)  # alice's hold expired
    assert store.get_image(first).held_by is None
    assert store.next_image(pid, "carol", todo).id == first
    store.release_hold(second, "carol")  # not hers: nothing changes
    assert store.get_image(second).held_by == "bob"
    store.save_annotation(second, 0, [row("b")], Status.submitted, "bob")  # submitting gives it back
    assert store.get_image(second).held_by is None
    store.release_hold(first, "carol")
    assert store.next_image(pid, "dave", todo).id == first
    assert store.next_image(pid, "erin", [Status.submitted]).id == second
    assert store.next_image(pid, "erin", []) is None


# ------------------------------------------------------------------------------------------------
# Users


def test_tokens_are_stored_only_as_hashes(store):
    new = store.add_user("alice", Role.labeler)
    assert new.user.name == "alice"
    assert new.user.role == Role.labeler
    assert len(new.token) >= 32
    with store.engine.connect() as connection:
        stored = [tuple(r) for r in connection.exec_driver_sql("SELECT * FROM users")]
    assert new.token not in str(stored)
    assert hashlib.sha256(new.token.encode()).hexdigest() in str(stored)
    assert store.user_for_token(new.token) == new.user
    assert store.user_for_token(new.token + "x") is None
    assert store.user_for_token("") is None
    with pytest.raises(Duplicate, match="user 'alice' already exists"):
        store.add_user("alice", Role.admin)


def test_admin_token_is_created_then_updated(store):
    admin = store.set_user_token("admin", Role.admin, "first-secret")
    assert store.user_for_token("first-secret") == admin
    again = store.set_user_token("admin", Role.admin, "second-secret")
    assert again.id == admin.id
    assert store.user_for_token("first-secret") is None
    assert store.user_for_token("second-secret") == admin
    store.add_user("bob", Role.reviewer)
    assert [(u.name, u.role) for u in store.list_users()] == [("admin", Role.admin), ("bob", Role.reviewer)]
    assert store.count_users() == 2


# ------------------------------------------------------------------------------------------------
# Predictions


def test_predictions_are_cached_per_model_version(store):
    iid = add_images(store, store.create_project(ProjectCreate(name="field")).id, 1)[0]
    assert store.get_prediction(iid, "m1") is None
    predicted = PredictedRow(u=[0.1, 0.5], v=[-0.8, 0.9], score=0.8, polyline=[[32.0, 43.0], [38.0, 5.0]])
    store.put_prediction(iid, PredictResponse(model_version="m1", rows=[predicted], elapsed_ms=12.0))
    cached = store.get_prediction(iid, "m1")
    assert cached.rows == [predicted]
    assert cached.elapsed_ms == 12.0
    assert cached.cached is True
    store.put_prediction(iid, PredictResponse(model_version="m1", rows=[], elapsed_ms=9.0))  # replaces
    assert store.get_prediction(iid, "m1").rows == []
    assert store.get_prediction(iid, "m2") is None
    with pytest.raises(NotFound):
        store.put_prediction(99, PredictResponse(model_version="m1", rows=[], elapsed_ms=1.0))


def test_cache_write_passes_over_images_deleted_meanwhile(store):
    keep = store.create_project(ProjectCreate(name="keep")).id
    gone = store.create_project(ProjectCreate(name="gone")).id
    kept, deleted = add_images(store, keep, 1)[0], add_images(store, gone, 1, first_seed=5)[0]
    store.delete_project(gone)
    answers = [(iid, PredictResponse(model_version="m1", rows=[], elapsed_ms=float(iid))) for iid in (kept, deleted)]
    assert store.put_predictions(answers) == 1
    assert store.get_prediction(kept, "m1").elapsed_ms == float(kept)
    assert store.get_predictions([kept, deleted], "m1").keys() == {kept}


def test_predict_looks_up_cache_and_file_together(store):
    """What a predict request reads before it runs the model: the cached answer of this model version, and the file."""
    pid = store.create_project(ProjectCreate(name="field")).id
    first, second = add_images(store, pid, 2)
    assert store.prediction_or_file(first, "m1") == (None, store.image_file(first))
    predicted = PredictedRow(u=[0.1, 0.5], v=[-0.8, 0.9], score=0.8, polyline=[[32.0, 43.0], [38.0, 5.0]])
    store.put_prediction(first, PredictResponse(model_version="m1", rows=[predicted], elapsed_ms=12.0))
    cached, path = store.prediction_or_file(first, "m1")
    assert cached.rows == [predicted]
    assert cached.cached
    assert path.read_bytes() == store.image_file(first).read_bytes()
    assert store.prediction_or_file(first, "m2")[0] is None  # another model's answer is not this one's
    assert store.prediction_or_file(second, "m1")[0] is None
    assert store.image_files([second, first]) == {first: store.image_file(first), second: store.image_file(second)}
    with pytest.raises(NotFound, match="image 99"):
        store.prediction_or_file(99, "m1")
    with pytest.raises(NotFound, match="image 99"):
        store.image_files([first, 99])


def test_hot_reads_see_every_commit_and_hold_no_transaction(store, db_url, tmp_path):
    """The hot reads run on pooled connections: they must still see what another server committed since,
    and leave nothing open that would block a writer or (PostgreSQL) sit "idle in transaction"."""
    pid = store.create_project(ProjectCreate(name="field")).id
    iid = add_images(store, pid, 1)[0]
    job = store.create_job(pid, PrelabelRequest(), "admin", "m1")
    assert store.get_job(job.id).status == JobStatus.queued
    assert store.prediction_or_file(iid, "m1")[0] is None
    other = Store(db_url, tmp_path / "images")  # a second server process on the same database
    try:
        other.cancel_job(job.id)
        other.put_prediction(iid, PredictResponse(model_version="m1", rows=[], elapsed_ms=7.0))
        assert store.get_job(job.id).status == JobStatus.cancelled
        assert store.prediction_or_file(iid, "m1")[0].elapsed_ms == 7.0
        assert store.get_predictions([iid], "m1")[iid].elapsed_ms == 7.0
        if store.kind == "postgresql":
            with other.engine.connect() as connection:
                states = connection.exec_driver_sql(
                    "SELECT state FROM pg_stat_activity WHERE datname = current_database() AND pid <> pg_backend_pid()"
                ).scalars().all()
            assert states, "no other connection to the database was found"
            assert "idle in transaction" not in states
        else:  # a read transaction left open would stop the WAL from being checkpointed past it
            with other.engine.connect() as connection:
                busy, _, _ = connection.exec_driver_sql("PRAGMA wal_checkpoint(TRUNCATE)").one()
            assert busy == 0
    finally:
        other.close()


@pytest.mark.parametrize("db_url", ["postgresql"], indirect=True)
def test_hot_reads_reconnect_after_the_database_dropped_them(store):
    """A PostgreSQL restart (here: every connection of this database terminated) costs no failed request."""
    pid = store.create_project(ProjectCreate(name="field")).id
    job = store.create_job(pid, PrelabelRequest(), "admin", "m1")
    assert store.get_job(job.id).done == 0  # a connection is now kept open
    with store.engine.connect() as connection:
        connection.exec_driver_sql("SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                                   "WHERE datname = current_database() AND pid <> pg_backend_pid()")
    assert store.get_job(job.id).status == JobStatus.queued


# ------------------------------------------------------------------------------------------------
# Jobs


def model_rows_for(iid: int, run: str = "") -> list[Row]:
    return [row(f"m{iid}{run}a", MODEL), row(f"m{iid}{run}b", MODEL, x=40)]


def run_job(store: Store, jid: int, batch: int = 2, stop_after: int | None = None, run: str = "") -> list[int]:
    """What the server's runner does: candidates in batches, one apply per image; the ids written."""
    written, handled = [], 0
    while images := store.prelabel_candidates(jid, batch):
        for image in images:
            if stop_after is not None and handled == stop_after:
                return written
            if store.apply_prelabel(jid, image.id, model_rows_for(image.id, run), "m1"):
                written.append(image.id)
            handled += 1
    store.set_job_status(jid, JobStatus.done)
    return written


def test_create_job_twice_is_busy(store):
    pid = store.create_project(ProjectCreate(name="field")).id
    add_images(store, pid, 3)
    job = store.create_job(pid, PrelabelRequest(), "admin", "m1")
    assert job.status == JobStatus.queued
    assert job.total == 3
    assert job.done == 0
    assert job.kind == "prelabel"
    assert job.created_by == "admin"
    with pytest.raises(JobBusy) as caught:
        store.create_job(pid, PrelabelRequest(only_unlabeled=False), "admin", "m1")
    assert caught.value.job == job
    assert store.cancel_job(job.id).status == JobStatus.cancelled
    assert store.create_job(pid, PrelabelRequest(), "admin", "m1").id != job.id
    with pytest.raises(NotFound, match="project 99 does not exist"):
        store.create_job(99, PrelabelRequest(), "admin", "m1")


def test_create_job_from_threads_one_wins(store):
    pid = store.create_project(ProjectCreate(name="field")).id
    results = together(6, lambda i: store.create_job(pid, PrelabelRequest(), f"user{i}", "m1"))
    jobs = [r for r in results if not isinstance(r, Exception)]
    assert len(jobs) == 1, results
    # Every loser is told a job is running, naming the winner's job.
    assert [r for r in results if r is not jobs[0] and not (isinstance(r, JobBusy) and r.job.id == jobs[0].id)] == []
    assert [j.id for j in store.active_jobs()] == [jobs[0].id]


@pytest.fixture
def worked_project(store):
    """One image of each kind a job may meet; returns (pid, ids by name)."""
    pid = store.create_project(ProjectCreate(name="field")).id
    names = ["unlabeled", "prelabeled", "in_progress", "submitted"]
    ids = dict(zip(names, add_images(store, pid, 4), strict=True))
    store.save_annotation(ids["prelabeled"], 0, [row("old-model", MODEL)], Status.prelabeled, "model:m0",
                          model_version="m0")
    people = [row("h", HUMAN), row("e", EDITED, x=20), row("old-model", MODEL, x=30)]
    store.save_annotation(ids["in_progress"], 0, people, Status.in_progress, "alice")
    store.save_annotation(ids["submitted"], 0, people[:2], Status.submitted, "bob")
    return pid, ids


@pytest.mark.parametrize(("only_unlabeled", "overwrite_human", "visited"), [
    (True, False, ["unlabeled"]),
    (False, False, ["unlabeled", "prelabeled"]),
    (False, True, ["unlabeled", "prelabeled", "in_progress", "submitted"]),
    (True, True, ["unlabeled", "prelabeled", "in_progress", "submitted"]),  # refreshing human work: model-only too
])
def test_prelabel_keeps_every_human_row(store, worked_project, only_unlabeled, overwrite_human, visited):
    pid, ids = worked_project
    before = {name: store.get_annotation(iid) for name, iid in ids.items()}
    job = store.create_job(pid, PrelabelRequest(only_unlabeled=only_unlabeled, overwrite_human=overwrite_human),
                           "admin", "m1")
    assert job.total == len(visited)
    assert run_job(store, job.id) == [ids[name] for name in visited]
    finished = store.get_job(job.id)
    assert finished.status == JobStatus.done
    assert finished.done == len(visited)
    assert finished.errors == 0
    for name, iid in ids.items():
        after = store.get_annotation(iid)
        if name not in visited:
            assert after == before[name]
            continue
        people = [r for r in before[name].rows if r.source != MODEL]
        assert after.rows == people + model_rows_for(iid)  # human and edited rows exactly as they were
        assert after.updated_by == "model:m1", name
        assert after.model_version == "m1", name
        assert after.version == before[name].version + 1, name
        assert store.history(iid)[0].job_id == job.id
        expected = Status.prelabeled if name in ("unlabeled", "prelabeled") else before[name].status
        assert after.status == expected


def test_image_saved_by_a_person_during_a_job_is_left_alone(store, worked_project):
    pid, ids = worked_project
    job = store.create_job(pid, PrelabelRequest(only_unlabeled=False), "admin", "m1")
    first, second = store.prelabel_candidates(job.id, 10)
    mine = [row("mine")]
    store.save_annotation(first.id, 0, mine, Status.in_progress, "alice")  # after the job picked it
    assert not store.apply_prelabel(job.id, first.id, model_rows_for(first.id), "m1")
    assert store.get_annotation(first.id).rows == mine
    assert len(store.history(first.id)) == 1
    assert [i.id for i in store.prelabel_candidates(job.id, 10)] == [second.id]  # the cursor moved on
    assert store.get_job(job.id).done == 1


def test_resumed_job_writes_each_image_once(store, db_url, tmp_path):
    pid = store.create_project(ProjectCreate(name="field")).id
    ids = add_images(store, pid, 5)
    job = store.create_job(pid, PrelabelRequest(), "admin", "m1")
    store.set_job_status(job.id, JobStatus.running)
    assert run_job(store, job.id, stop_after=2) == ids[:2]
    store.close()  # the server dies mid-job

    restarted = Store(db_url, tmp_path / "images")
    try:
        [resumed] = restarted.active_jobs()
        assert resumed.id == job.id
        assert resumed.status == JobStatus.running
        assert resumed.done == 2
        assert resumed.total == 5
        assert [i.id for i in restarted.prelabel_candidates(job.id, 10)] == ids[2:]
        assert not restarted.apply_prelabel(job.id, ids[1], model_rows_for(ids[1], "again"), "m1")  # replayed
        assert run_job(restarted, job.id, run="second") == ids[2:]
        assert [len(restarted.history(iid)) for iid in ids] == [1] * 5
        assert restarted.get_annotation(ids[0]).rows == model_rows_for(ids[0])
        assert restarted.get_job(job.id).done == 5
        assert restarted.active_jobs() == []
    finally:
        restarted.close()


def test_one_batch_writes_what_qualifies_and_moves_the_cursor_past_all(store):
    pid = store.create_project(ProjectCreate(name="field")).id
    ids = add_images(store, pid, 4)
    human = [row("h", HUMAN, x=10)]
    store.save_annotation(ids[1], 0, human, Status.in_progress, "ana")  # a person's work: not a candidate
    store.save_annotation(ids[3], 0, [row("old", MODEL)], Status.prelabeled, "model:m0")
    job = store.create_job(pid, PrelabelRequest(only_unlabeled=False, overwrite_human=True), "admin", "m1")
    batch = [(iid, model_rows_for(iid)) for iid in ids]
    assert store.apply_prelabels(job.id, batch, "m1") == [True, True, True, True]
    merged = store.get_annotation(ids[1])
    assert merged.rows[0] == human[0]
    assert [r.id for r in merged.rows[1:]] == [f"m{ids[1]}a", f"m{ids[1]}b"]
    assert merged.status == Status.in_progress  # kept: a person's status is not the job's to change
    refreshed = store.get_annotation(ids[3])
    assert [r.id for r in refreshed.rows] == [f"m{ids[3]}a", f"m{ids[3]}b"]
    assert refreshed.version == 2
    assert [store.get_annotation(i).status for i in (ids[0], ids[2])] == [Status.prelabeled] * 2
    after = store.get_job(job.id)
    assert after.done == 4
    assert store.prelabel_candidates(job.id, 10) == []
    assert store.apply_prelabels(job.id, batch, "m1") == [False] * 4  # a replayed batch writes nothing
    assert store.get_annotation(ids[0]).version == 1


def test_cancelled_job_stops_and_stays_cancelled(store):
    pid = store.create_project(ProjectCreate(name="field")).id
    ids = add_images(store, pid, 3)
    job = store.create_job(pid, PrelabelRequest(), "admin", "m1")
    store.set_job_status(job.id, JobStatus.running)
    assert store.apply_prelabel(job.id, ids[0], model_rows_for(ids[0]), "m1")
    assert store.cancel_job(job.id).status == JobStatus.cancelled
    assert store.prelabel_candidates(job.id, 10) == []
    assert not store.apply_prelabel(job.id, ids[1], model_rows_for(ids[1]), "m1")  # a runner a moment late
    assert store.get_annotation(ids[1]).version == 0
    assert store.set_job_status(job.id, JobStatus.done).status == JobStatus.cancelled
    assert store.cancel_job(job.id).done == 1
    assert store.active_jobs() == []
    with pytest.raises(NotFound, match="job 99 does not exist"):
        store.cancel_job(99)


def test_failed_images_are_counted_and_the_last_messages_kept(store):
    pid = store.create_project(ProjectCreate(name="field")).id
    ids = add_images(store, pid, 2)
    job = store.create_job(pid, PrelabelRequest(), "admin", "m1")
    store.fail_prelabel(job.id, ids[0], "cannot decode")
    failed = store.fail_prelabel(job.id, ids[1], "out of memory")
    assert failed.done == 2
    assert failed.errors == 2
    assert failed.error_messages == [f"image {ids[0]}: cannot decode", f"image {ids[1]}: out of memory"]
    assert store.prelabel_candidates(job.id, 10) == []
    for i in range(1, 26):  # a job that meets many bad images keeps the last 20 messages
        failed = store.fail_prelabel(job.id, ids[1] + i, f"reason {i}")
    assert failed.done == 27
    assert failed.errors == 27
    assert len(failed.error_messages) == 20
    assert failed.error_messages[-1] == f"image {ids[1] + 25}: reason 25"
    final = store.set_job_status(job.id, JobStatus.failed, message="model crashed")
    assert final.status == JobStatus.failed
    assert final.error_messages[-1] == "model crashed"


# ------------------------------------------------------------------------------------------------
# Deleting a project


def test_delete_project_removes_everything(store):
    doomed = store.create_project(ProjectCreate(name="doomed")).id
    kept = store.create_project(ProjectCreate(name="kept")).id
    ids = add_images(store, doomed, 3)
    shared = store.add_image(kept, "shared.png", image_bytes(seed=0))  # the same bytes as doomed's first image
    store.save_annotation(ids[0], 0, [row("a")], Status.submitted, "alice")
    store.put_prediction(ids[1], PredictResponse(model_version="m1", rows=[], elapsed_ms=1.0))
    job = store.create_job(doomed, PrelabelRequest(), "admin", "m1")
    store.apply_prelabel(job.id, ids[1], model_rows_for(ids[1]), "m1")
    store.delete_project(doomed)

    with pytest.raises(NotFound):
        store.get_project(doomed)
    with pytest.raises(NotFound):
        store.get_image(ids[0])
    with pytest.raises(NotFound):
        store.get_job(job.id)
    assert [p.name for p in store.list_projects()] == ["kept"]
    assert [table_count(store, t) for t in ("images", "revisions", "predictions", "jobs")] == [1, 0, 0, 0]
    assert stored_files(store) == [store.image_file(shared.id).name]  # the shared file stays, the others go
    with pytest.raises(NotFound):
        store.delete_project(doomed)
