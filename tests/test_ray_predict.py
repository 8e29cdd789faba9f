"""Pre-labeling on Ray: `rowdetr predict --ray` writes what `rowdetr predict` writes and resumes after a kill;
`rowdetr serve --prelabel-backend ray=ADDRESS` stores a job's rows as the model thread does, human rows untouched.

One local Ray for the module, started here as `--ray` without an address starts one; the command lines and the
server join it by its address.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import cv2
import pytest
import ray
from live_server import LiveServer
from models import tiny_checkpoint

from annotations.schemas import JobStatus, PrelabelRequest, ProjectCreate, Row, RowSource, Status
from annotations.store import Store
from app.jobs import PrelabelRunner
from app.model_service import ModelService
from app.ray_prelabel import RAY_NAMESPACE
from rowdetr.cli import main
from rowdetr.data.synthetic import write_dataset
from rowdetr.inspect.frames import video_frames
from rowdetr.predict_files import predict_files
from rowdetr.ray_predict import DONE_LOG, RayOptions, connect, decode_in_actors, done_images
from rowdetr.weights import default_checkpoint

IMAGES = 200
VIDEO_FRAMES = 40
SIZE = (96, 64)  # small: the model's work is not what is tested
REPO = Path(__file__).resolve().parent.parent


def make_field(root: Path) -> tuple[Path, Path, Path]:
    """200 synthetic images, a tiny model, and `rowdetr predict`'s output for them without Ray."""
    write_dataset("easy", IMAGES, 0, SIZE, root / "data", progress=False)
    checkpoint = tiny_checkpoint(root, seed=0)
    predict_files([str(root / "data" / "images")], root / "reference", checkpoint=checkpoint, threshold=0.3)
    return root / "data" / "images", checkpoint, root / "reference"


@pytest.fixture(scope="module")
def field_made(tmp_path_factory):
    """The field, made on a thread while Ray starts (which mostly waits for its processes)."""
    with ThreadPoolExecutor(max_workers=1) as pool:
        yield pool.submit(make_field, tmp_path_factory.mktemp("field"))


@pytest.fixture(scope="module")
def ray_address(field_made):
    connect(None, num_cpus=3)  # a local Ray, as `--ray` without an address starts one
    yield ray.get_runtime_context().gcs_address
    ray.shutdown()


@pytest.fixture(scope="module")
def field(field_made, ray_address):
    return field_made.result()


def files_of(folder: Path) -> dict[str, bytes]:
    return {path.name: path.read_bytes() for path in sorted(folder.iterdir())}


def ray_predict_args(address: str, images: Path, checkpoint: Path, out: Path, *extra: str) -> list[str]:
    return ["predict", "--ray", address, str(images), "--out", str(out), "--model", str(checkpoint),
            "--threshold", "0.3", *extra]


@pytest.mark.parametrize("decode", ["tasks", "actors"])
def test_the_ray_pipeline_writes_what_predict_writes(ray_address, field, tmp_path, decode):
    images, checkpoint, reference = field
    assert main(ray_predict_args(ray_address, images, checkpoint, tmp_path, "--ray-actors", "2",
                                 "--ray-decode", decode)) == 0
    labels = files_of(tmp_path / "labels")
    assert len(labels) == IMAGES
    assert labels == files_of(reference / "labels")  # byte for byte
    assert files_of(tmp_path / "overlays") == files_of(reference / "overlays")


def test_actors_that_decode_a_video_write_every_kept_frame_as_predict_writes_its_image(ray_address, field,
                                                                                        tmp_path):
    images, checkpoint, _ = field
    video = tmp_path / "drive.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10, SIZE)
    for path in sorted(images.iterdir())[:VIDEO_FRAMES]:
        writer.write(cv2.imread(str(path)))
    writer.release()
    frames = tmp_path / "frames"  # the frames as the pipeline decodes them, as lossless images
    frames.mkdir()
    for frame in video_frames(video, every=2):
        cv2.imwrite(str(frames / f"{frame.name}.png"), cv2.cvtColor(frame.image, cv2.COLOR_RGB2BGR))
    predict_files([str(frames)], tmp_path / "reference", checkpoint=checkpoint, threshold=0.3, overlays=False)

    out = tmp_path / "out"
    assert main(ray_predict_args(ray_address, video, checkpoint, out, "--every", "2", "--no-overlays",
                                 "--ray-decode", "actors")) == 0
    labels = files_of(out / "labels")
    assert len(labels) == VIDEO_FRAMES // 2  # more than one batch of decoded frames
    assert labels == files_of(tmp_path / "reference" / "labels")


def test_a_killed_pipeline_resumes_without_redoing_finished_images(ray_address, field, tmp_path, capsys):
    images, checkpoint, reference = field
    log = tmp_path / DONE_LOG
    command = [sys.executable, "-m", "rowdetr.cli", *ray_predict_args(ray_address, images, checkpoint, tmp_path,
                                                                    "--no-overlays", "--batch-size", "1")]
    process = subprocess.Popen(command, cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                               env=dict(os.environ, OMP_NUM_THREADS="1"))
    try:
        deadline = time.monotonic() + 90
        while not (log.is_file() and log.read_text().count("\n") >= 10):
            assert process.poll() is None, "the pipeline ended before it wrote 10 images"
            assert time.monotonic() < deadline, "the pipeline wrote no 10 images in 90 s"
            time.sleep(0.02)
        process.send_signal(signal.SIGKILL)
    finally:
        process.kill()
        process.wait()
    finished = [line.split("\t")[0] for line in log.read_text().splitlines()]
    assert 10 <= len(finished) < IMAGES, "killed after it had finished: nothing to resume"
    before = {name: os.stat(tmp_path / "labels" / f"{name}.json") for name in finished}

    assert main(ray_predict_args(ray_address, images, checkpoint, tmp_path, "--no-overlays")) == 0
    assert f"{IMAGES - len(finished)} predictions" in capsys.readouterr().out
    for name, stat in before.items():  # the same file, never written again
        after = os.stat(tmp_path / "labels" / f"{name}.json")
        assert (after.st_ino, after.st_mtime_ns) == (stat.st_ino, stat.st_mtime_ns), name
    assert files_of(tmp_path / "labels") == files_of(reference / "labels")
    logged = [line.split("\t")[0] for line in log.read_text().splitlines()]
    assert sorted(logged) == sorted(path.stem for path in images.iterdir())  # each image written once


# ------------------------------------------------------------------------------------------------
# The server's pre-label job on Ray, against the model thread's


HUMAN_ROW = Row(id="person1", points=[[10.0, 60.0], [40.0, 2.0]], u=[0.0, 0.3, 0.1], v=[0.0, -0.9, 0.95],
                source=RowSource.human)
JOB_IMAGES = 6


def seeded_project(data_dir: Path, images: Path) -> tuple[int, list[int]]:
    """A project of the first images, a person's row on the second one; returns (project id, image ids)."""
    store = Store(f"sqlite:///{(data_dir / 'rowdetr.db').resolve()}", data_dir / "images")
    try:
        pid = store.create_project(ProjectCreate(name="field")).id
        ids = [store.add_image(pid, path.name, path.read_bytes()).id
               for path in sorted(images.iterdir())[:JOB_IMAGES]]
        store.save_annotation(ids[1], 0, [HUMAN_ROW], Status.in_progress, "admin")
    finally:
        store.close()
    return pid, ids


def stored_rows(data_dir: Path, ids: list[int]) -> list[list[tuple]]:
    """Each image's rows as the editor opens them, without their ids (new for every job)."""
    store = Store(f"sqlite:///{(data_dir / 'rowdetr.db').resolve()}", data_dir / "images")
    try:
        return [[(r.source, r.points, r.u, r.v, r.score) for r in store.get_annotation(iid).rows] for iid in ids]
    finally:
        store.close()


def in_process_job(data_dir: Path, pid: int, checkpoint: Path) -> None:
    """The job on the server's own model thread, as `rowdetr serve` runs it without a backend flag."""
    store = Store(f"sqlite:///{(data_dir / 'rowdetr.db').resolve()}", data_dir / "images")
    model = ModelService(checkpoint, store, 1, refine=True)
    runner = PrelabelRunner(store, model, batch_size=4)
    try:
        job = store.create_job(pid, PrelabelRequest(only_unlabeled=False, overwrite_human=True), "admin",
                               model.model_version)
        runner.start()
        runner.submit(job)
        deadline = time.monotonic() + 60
        while store.get_job(job.id).status.active:
            assert time.monotonic() < deadline, "the in-process job did not end"
            time.sleep(0.05)
        assert store.get_job(job.id).status == JobStatus.done
    finally:
        runner.stop()
        model.close()
        store.close()


def prelabel_actors() -> list[str]:
    """The pre-label actors servers have started on the module's Ray, by name."""
    return [actor["name"] for actor in ray.util.list_named_actors(all_namespaces=True)
            if actor["namespace"] == RAY_NAMESPACE]


def test_a_server_prelabels_on_ray_as_on_its_model_thread(ray_address, tmp_path):
    images = write_dataset("mixed", JOB_IMAGES, 1, (320, 192), tmp_path / "field", progress=False)[0].parent
    checkpoint = default_checkpoint()  # a model that finds the rows, so that there are rows to compare
    on_ray, in_process = tmp_path / "ray" / "data", tmp_path / "model" / "data"
    for folder in (on_ray, in_process):
        folder.mkdir(parents=True)
    pid, ids = seeded_project(on_ray, images)
    seeded_project(in_process, images)
    in_process_job(in_process, pid, checkpoint)

    server = LiveServer(on_ray, "--model", str(checkpoint), "--prelabel-batch", "4",
                        "--prelabel-backend", f"ray={ray_address}").start()
    try:
        with server.client() as client:
            job = client.post(f"/api/projects/{pid}/prelabel",
                              json={"only_unlabeled": False, "overwrite_human": True}).json()
            deadline = time.monotonic() + 60
            while (job := client.get(f"/api/jobs/{job['id']}").json())["status"] in ("queued", "running"):
                assert time.monotonic() < deadline, f"the job on Ray did not end: {job}"
                time.sleep(0.1)
        assert (job["status"], job["done"], job["errors"]) == ("done", JOB_IMAGES, 0), job
        assert len(prelabel_actors()) == 1, "the job's batches were not predicted on Ray"
    finally:
        server.stop()

    rows = stored_rows(on_ray, ids)
    assert rows == stored_rows(in_process, ids)
    model_rows = [row for image_rows in rows for row in image_rows if row[0] == RowSource.model]
    assert len(model_rows) >= JOB_IMAGES, "the model found next to no rows: nothing much compared"
    human = [row for row in rows[1] if row[0] == RowSource.human]
    assert human == [(RowSource.human, HUMAN_ROW.points, HUMAN_ROW.u, HUMAN_ROW.v, None)]


def test_a_rerun_redoes_what_another_model_wrote_or_a_kill_cut_short(tmp_path):
    (tmp_path / "labels").mkdir()
    for name in ("a", "b", "c", "d"):
        (tmp_path / "labels" / f"{name}.json").write_text("{}")
    (tmp_path / DONE_LOG).write_text("a\tv2\nb\tv1\nc\tv1\nc\tv2\ne\tv2\nd")  # d: the line a kill cut short
    assert done_images(tmp_path, "v2") == {"a", "c"}  # b by another model; e has no JSON
    assert done_images(tmp_path, "v1") == {"b"}  # c was written again by v2


def test_actors_decode_their_own_images_only_where_they_take_every_cpu():
    assert decode_in_actors(RayOptions(actors=2, threads=1), cluster_cpus=2)
    assert decode_in_actors(RayOptions(actors=1, threads=2), cluster_cpus=2)
    assert not decode_in_actors(RayOptions(actors=1, threads=1), cluster_cpus=2)  # a core for decode tasks
    assert not decode_in_actors(RayOptions(actors=8, threads=1, gpus=1.0), cluster_cpus=8)  # GPUs wait for no decode
    assert decode_in_actors(RayOptions(actors=1, decode="actors"), cluster_cpus=16)
    assert not decode_in_actors(RayOptions(actors=4, decode="tasks"), cluster_cpus=4)


def test_the_command_line_offers_every_decode_place_the_pipeline_knows():
    import argparse

    from rowdetr.cli import build_parser
    from rowdetr.ray_predict import DECODE_PLACES

    [commands] = [a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction)]
    [decode] = [a for a in commands.choices["predict"]._actions if a.dest == "ray_decode"]
    assert tuple(decode.choices) == DECODE_PLACES
