"""A full disk and a read-only disk or database under a real `rowdetr serve`: every failed write is answered
in JSON (507 full, 503 read-only or unavailable) on a connection that keeps working, and nothing half-done
is left stored once the storage is back.

The data folder is a file system of its own, mounted for the test (the tests run as root): a 4 MB tmpfs
to fill, or a small ext4 image mounted with `errors=remount-ro`, where the kernel's own error path
(`/sys/fs/ext4/<device>/trigger_fs_error`) turns it read-only under the running server, as a failing
disk does. On PostgreSQL the image files are on that file system and the database is made read-only
(`default_transaction_read_only`, the server's connections ended), as a hot standby answers writes.
"""

from __future__ import annotations

import errno
import os
import sqlite3
import subprocess
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import httpx
import sqlalchemy as sa
from live_server import LiveServer
from samples import synthetic_png
from sqlalchemy.pool import NullPool

ROWS = [{"points": [[100.0 + 40 * j, 380.0], [110.0 + 40 * j, 200.0], [120.0 + 40 * j, 10.0]]} for j in range(12)]




def run(*command: str) -> None:
    subprocess.run(command, check=True, capture_output=True)


@contextmanager
def mounted(device: str, folder: Path, *options: str) -> Iterator[Path]:
    """`mount` for the test's duration; unmounted after it, whatever happened."""
    folder.mkdir(parents=True, exist_ok=True)
    run("mount", *options, device, str(folder))
    try:
        yield folder
    finally:
        if subprocess.run(["umount", str(folder)], capture_output=True).returncode != 0:
            run("umount", "-l", str(folder))  # something still holds it open: detach it anyway


def fill(folder: Path) -> Path:
    """Write a file until the file system is full; return it (delete it to free the space)."""
    filler = folder / "filler"
    chunk = b"\0" * 65536
    with open(filler, "wb") as file:
        try:
            while True:
                file.write(chunk)
                file.flush()
        except OSError as error:
            assert error.errno == errno.ENOSPC, error
    return filler


def local_port(response: httpx.Response) -> int:
    """The client's port of the connection that carried `response`: a new port means a new connection."""
    return response.extensions["network_stream"].get_extra_info("client_addr")[1]


def server_for(data: Path, db_url: str) -> LiveServer:
    """A server on `data`: its SQLite database in there too, or the given PostgreSQL database."""
    return LiveServer(data, *([] if db_url.startswith("sqlite") else ["--db", db_url]))


def start_labeling(client: httpx.Client) -> tuple[int, int, bytes]:
    """A project with one image annotated once: (project id, image id, the image's bytes)."""
    project = client.post("/api/projects", json={"name": "field"})
    assert project.status_code == 201, project.text
    png = synthetic_png(1)
    upload = client.post(f"/api/projects/{project.json()['id']}/images", files=[("files", ("a.png", png, "image/png"))])
    assert upload.status_code == 201, upload.text
    iid = upload.json()[0]["id"]
    saved = client.put(f"/api/images/{iid}/annotation", json={"base_version": 0, "rows": ROWS})
    assert saved.status_code == 200, saved.text
    return project.json()["id"], iid, png


def try_writes(client: httpx.Client, pid: int, iid: int, expected: dict[str, int]) -> None:
    """A save, an upload and a project creation each get the expected status, a failure in JSON, and
    every answer, and a read after them, comes on the connection that carried the read before them."""
    before = client.get(f"/api/images/{iid}/annotation")
    assert before.status_code == 200 and before.json()["version"] == 1
    port = local_port(before)
    answers = {
        "save": client.put(f"/api/images/{iid}/annotation", json={"base_version": 1, "rows": ROWS[:3]}),
        "upload": client.post(f"/api/projects/{pid}/images",
                              files=[("files", ("b.png", synthetic_png(2), "image/png"))]),
        "project": client.post("/api/projects", json={"name": "second"}),
    }
    for what, answer in answers.items():
        assert answer.status_code == expected[what], (what, answer.status_code, answer.text)
        if expected[what] >= 500:
            assert answer.headers["content-type"] == "application/json", (what, answer.text)
            assert answer.json()["detail"].startswith("storage: "), (what, answer.text)
        assert local_port(answer) == port, f"{what}: the server dropped the connection"
    after = client.get(f"/api/images/{iid}/annotation")
    assert after.status_code == 200, after.text
    assert after.json()["version"] == (1 if expected["save"] >= 500 else 2)
    assert local_port(after) == port, "the server dropped the connection"


def images_whole(client: httpx.Client, pid: int, count: int) -> None:
    """The project has `count` images, each with its file; a new upload then stores and serves its file."""
    images = client.get(f"/api/projects/{pid}/images").json()["items"]
    assert len(images) == count, images
    for image in images:
        assert client.get(f"/api/images/{image['id']}/file").status_code == 200, image
    upload = client.post(f"/api/projects/{pid}/images", files=[("files", ("b.png", synthetic_png(2), "image/png"))])
    assert upload.status_code == 201, upload.text
    assert client.get(f"/api/images/{upload.json()[0]['id']}/file").content == synthetic_png(2)


def nothing_partial(client: httpx.Client, pid: int, iid: int, png: bytes) -> None:
    """Once the storage is back: the refused save bumped no version and left no revision, the refused
    project does not exist, the refused upload left no image; then each of them goes through."""
    assert [r["version"] for r in client.get(f"/api/images/{iid}/history").json()] == [1]
    assert client.get(f"/api/images/{iid}/file").content == png
    saved = client.put(f"/api/images/{iid}/annotation", json={"base_version": 1, "rows": ROWS[:3]})
    assert saved.status_code == 200 and saved.json()["version"] == 2, saved.text
    assert [r["version"] for r in client.get(f"/api/images/{iid}/history").json()] == [2, 1]
    assert "second" not in [p["name"] for p in client.get("/api/projects").json()]
    assert client.post("/api/projects", json={"name": "second"}).status_code == 201
    images_whole(client, pid, count=1)


def sqlite_consistent(database: Path) -> None:
    """SQLite's own check, and every image's version is its newest revision (a bump without its revision,
    or the reverse, would show here)."""
    connection = sqlite3.connect(database)
    try:
        assert connection.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
        mismatched = connection.execute(
            "SELECT id, version FROM images WHERE version != "
            "(SELECT coalesce(max(version), 0) FROM revisions WHERE revisions.image_id = images.id)").fetchall()
        assert mismatched == []
    finally:
        connection.close()


def no_temp_files(data: Path) -> None:
    assert not list((data / "images").rglob(".upload-*")), "a half-written image file was left"


# ------------------------------------------------------------------------------------------------
# A full disk


def test_full_disk_answers_507_keeps_the_connection_and_stores_nothing_partial(tmp_path, db_url):
    sqlite = db_url.startswith("sqlite")  # on PostgreSQL only the image files are on the full disk
    with mounted("tmpfs", tmp_path / "data", "-t", "tmpfs", "-o", "size=4m") as data:
        live = server_for(data, db_url).start()
        try:
            with live.client() as client:
                pid, iid, png = start_labeling(client)
                filler = fill(data)
                try_writes(client, pid, iid, {"save": 507 if sqlite else 200, "upload": 507,
                                              "project": 507 if sqlite else 201})
                no_temp_files(data)
                filler.unlink()
                if sqlite:
                    nothing_partial(client, pid, iid, png)
                else:
                    images_whole(client, pid, count=1)
        finally:
            live.stop()
        if sqlite:
            sqlite_consistent(data / "rowdetr.db")


# ------------------------------------------------------------------------------------------------
# A disk that turns read-only under the server, and a read-only PostgreSQL database


def device_of(folder: Path) -> str:
    """The device of the file system mounted at `folder` (e.g. /dev/loop3)."""
    for line in Path("/proc/self/mounts").read_text().splitlines():
        device, point, *_ = line.split()
        if point == str(folder):
            return device
    raise AssertionError(f"nothing is mounted at {folder}")


def fail_disk(data: Path) -> None:
    """What ext4 does on a disk error with errors=remount-ro: the journal is aborted and the file system
    turns read-only at once, files open for writing included."""
    os.sync()  # what the server has committed is on the disk image, as a real disk would have it by now
    Path(f"/sys/fs/ext4/{Path(device_of(data)).name}/trigger_fs_error").write_text("test: a failing disk\n")
    try:
        (data / "probe").touch()
    except OSError as error:
        assert error.errno == errno.EROFS, error
    else:
        raise AssertionError(f"{data} is still writable")


def set_read_only(db_url: str, read_only: bool) -> None:
    """Make new sessions of the PostgreSQL database read-only (or not again), and end the server's sessions
    so that it reconnects to a read-only database."""
    engine = sa.create_engine(db_url, isolation_level="AUTOCOMMIT", poolclass=NullPool)
    try:
        with engine.connect() as connection:
            connection.exec_driver_sql("SET default_transaction_read_only = off")
            name = connection.exec_driver_sql("SELECT current_database()").scalar_one()
            connection.exec_driver_sql(f'ALTER DATABASE "{name}" SET default_transaction_read_only = '
                                       f'{"on" if read_only else "off"}')
            connection.exec_driver_sql("SELECT pg_terminate_backend(pid) FROM pg_stat_activity "
                                       "WHERE datname = current_database() AND pid <> pg_backend_pid()")
    finally:
        engine.dispose()


def test_read_only_storage_answers_503_keeps_the_connection_and_stores_nothing_partial(tmp_path, db_url):
    sqlite = db_url.startswith("sqlite")
    disk = tmp_path / "disk.ext4"
    with open(disk, "wb") as file:
        file.truncate(32 * 2**20)
    run("mkfs.ext4", "-q", "-F", str(disk))
    loop = ("-o", "loop,errors=remount-ro")
    with mounted(str(disk), tmp_path / "data", *loop) as data:
        live = server_for(data, db_url).start()
        try:
            with live.client() as client:
                pid, iid, png = start_labeling(client)
                fail_disk(data)
                if not sqlite:
                    set_read_only(db_url, True)
                try_writes(client, pid, iid, {"save": 503, "upload": 503, "project": 503})
                assert client.get("/api/health").status_code == 200
        finally:
            live.stop()
    # The disk is replaced (here: repaired) and the database made writable: a new server finds what was
    # committed before the failure, and nothing of the refused writes.
    assert subprocess.run(["e2fsck", "-f", "-y", str(disk)], capture_output=True).returncode in (0, 1)
    if not sqlite:
        set_read_only(db_url, False)
    with mounted(str(disk), tmp_path / "data", *loop) as data:
        live = server_for(data, db_url).start()
        try:
            with live.client() as client:
                nothing_partial(client, pid, iid, png)
            no_temp_files(data)
        finally:
            live.stop()
        if sqlite:
            sqlite_consistent(data / "rowdetr.db")
