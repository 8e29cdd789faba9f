"""Model inspection: the rerun recording read back, the viser view's controls, `predict --rerun`, `inspect --viser`.

Recordings are read back with rerun's own RrdReader, so these tests check the file a viewer gets.
The model is the shipped demo checkpoint (M = 30 queries); the size test uses an untrained
M = 100 model at 640x384, as the size target is stated for.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import cv2
import httpx
import numpy as np
import pytest
import torch
from browser import launch_chromium
from live_server import free_port
from rerun.chunk import RrdReader

from rowdetr.cli import main
from rowdetr.data.synthetic import generate
from rowdetr.inference import Prediction, Predictor
from rowdetr.inspect.frames import (
    ATTENTION_RADIUS,
    CURVE_SAMPLES,
    InspectFrame,
    QuerySelectionError,
    parse_queries,
    query_color,
    video_frames,
)
from rowdetr.inspect.recording import FRAME_TIMELINE, grpc_url, recording_bytes
from rowdetr.inspect.viewer_assets import rerun_executable
from rowdetr.inspect.viser_view import ENCODER_STAGE, FrameCatalog, ViserInspector, stage_names
from rowdetr.model import build_model, get_config
from rowdetr.weights import default_checkpoint

ROOT = Path(__file__).resolve().parent.parent
SCREENSHOTS = os.environ.get("ROWDETR_SCREENSHOT_DIR")  # set to save the README pictures


@pytest.fixture(scope="module")
def predictor() -> Predictor:
    torch.set_num_threads(1)
    return Predictor.from_checkpoint(default_checkpoint())


@pytest.fixture(scope="module")
def frame(predictor) -> InspectFrame:
    sample = generate("mixed", 7, (640, 384))
    return InspectFrame("field", sample.image, predictor.predict(sample.image, 0.5, intermediates=True),
                        ground_truth=sample.rows)


def read_rrd(data: bytes, tmp_path: Path) -> dict[str, dict[str, list]]:
    """entity path -> column name -> the values of every row of that column (time-ordered per chunk)."""
    path = tmp_path / f"r{time.monotonic_ns()}.rrd"
    path.write_bytes(data)
    columns: dict[str, dict[str, list]] = defaultdict(lambda: defaultdict(list))
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            columns[chunk.entity_path][name.split(":")[-1]] += batch.column(name).to_pylist()
    return columns


# ------------------------------------------------------------------------------------------------
# The recording


def test_recording_has_every_entity_with_counts_colors_and_weighted_radii(frame, tmp_path):
    data = recording_bytes(frame)
    entities = read_rrd(data, tmp_path)
    inter = frame.inter
    M = frame.num_queries
    M_, heads, L, P = inter.attention_weights.shape
    expected = {"/", "/image", "/ground_truth", "/encoder/proposals", "/decoder/final/rows", "/sampler/points",
                "/sampler/offsets"}
    expected |= {f"/decoder/layer_{i}/rows" for i in range(frame.num_layers)}
    expected |= {f"/attention/level_{level}" for level in range(L)}
    assert {e for e in entities if not e.startswith("/__")} == expected  # /__properties: the recording's name

    proposals = entities["/encoder/proposals"]
    assert len(proposals["strips"][0]) == M
    assert proposals["class_ids"][0] == list(range(M))
    names = [label.split()[0] for label in proposals["labels"][0]]
    assert names == [f"q{q}" for q in proposals["class_ids"][0]]  # one name per query in every view
    ranks = [label.split()[1] for label in proposals["labels"][0]]
    assert sorted(ranks) == sorted(f"#{r}" for r in range(M))  # and the proposal's rank (and score)
    for i in range(frame.num_layers):
        assert len(entities[f"/decoder/layer_{i}/rows"]["strips"][0]) == M
    for name in [f"/decoder/layer_{i}/rows" for i in range(frame.num_layers)] + ["/decoder/final/rows"]:
        labeled = entities[name]
        assert [label.split()[0] for label in labeled["labels"][0]] == [f"q{q}" for q in labeled["class_ids"][0]]
    final = entities["/decoder/final/rows"]
    assert final["class_ids"][0] == [r.query for r in frame.prediction.rows]
    assert len(frame.prediction.rows) >= 1
    assert len(entities["/ground_truth"]["strips"][0]) == len(frame.ground_truth)
    assert entities["/image"]["media_type"][0] == ["image/jpeg"]
    assert entities["/image"][FRAME_TIMELINE] == [0]

    # M x heads x levels x points attention points in all, one entity per level, query id as class id
    total = 0
    for level in range(L):
        points = entities[f"/attention/level_{level}"]
        radii = np.array(points["radii"][0])
        weights = inter.attention_weights[:, :, level].reshape(-1)
        assert len(points["positions"][0]) == len(radii) == M * heads * P
        assert points["class_ids"][0] == np.repeat(np.arange(M), heads * P).tolist()
        np.testing.assert_allclose(radii, weights * ATTENTION_RADIUS * frame.width, rtol=1e-5, atol=1e-6)
        xy = np.array(points["positions"][0])
        np.testing.assert_allclose(xy, inter.attention_locations[:, :, level].reshape(-1, 2) * [640, 384], atol=1e-3)
        total += len(radii)
    assert total == M * heads * L * P
    S, Np = inter.sampler_offsets.shape[1:3]
    assert len(entities["/sampler/points"]["positions"][0]) == M * S
    assert len(entities["/sampler/offsets"]["vectors"][0]) == M * S * Np

    # one colour per query, the same in every view: the root annotation context
    context = entities["/"]["context"][0][0]
    assert len(context) == M
    for entry in context[:10]:
        info = entry["class_description"]["info"]
        r, g, b = query_color(info["id"])
        assert info["color"] == (r << 24) | (g << 16) | (b << 8) | 0xFF
    assert len(RrdReader(tmp_path / next(p.name for p in tmp_path.iterdir())).blueprints()) == 1


def test_a_query_subset_keeps_only_those_queries(frame, tmp_path):
    entities = read_rrd(recording_bytes(frame, parse_queries("5, 2", frame.num_queries)), tmp_path)
    _, heads, L, P = frame.inter.attention_weights.shape
    assert entities["/encoder/proposals"]["class_ids"][0] == [2, 5]
    assert entities["/decoder/layer_0/rows"]["class_ids"][0] == [2, 5]
    for level in range(L):
        assert set(entities[f"/attention/level_{level}"]["class_ids"][0]) == {2, 5}
        assert len(entities[f"/attention/level_{level}"]["radii"][0]) == 2 * heads * P
    assert set(entities["/decoder/final/rows"]["class_ids"][0]) <= {2, 5}


@pytest.mark.parametrize("text", ["x", "1,,a", "30", "-1", " , "])
def test_bad_query_lists_are_refused(text):
    with pytest.raises(QuerySelectionError):
        parse_queries(text, 30)
    assert parse_queries("", 30) is None
    assert parse_queries(None, 30) is None


def test_one_image_with_100_queries_stays_under_3_mb(tmp_path):
    torch.manual_seed(0)
    config = get_config("fast")
    assert config.num_queries == 100
    predictor = Predictor(build_model(config), config, "untrained-fast")
    image = generate("mixed", 3, (640, 384)).image
    prediction = predictor.predict(image, 0.0, intermediates=True)
    data = recording_bytes(InspectFrame("m100", image, prediction))
    entities = read_rrd(data, tmp_path)
    M, heads, L, P = prediction.intermediates.attention_weights.shape
    assert M == 100
    assert sum(len(entities[f"/attention/level_{level}"]["radii"][0]) for level in range(L)) == M * heads * L * P
    assert len(data) < 3_000_000


def test_grpc_url():
    assert grpc_url("127.0.0.1:9876") == "rerun+http://127.0.0.1:9876/proxy"
    assert grpc_url("rerun+http://127.0.0.1:1/proxy") == "rerun+http://127.0.0.1:1/proxy"
    with pytest.raises(ValueError):
        grpc_url("nohost")


# ------------------------------------------------------------------------------------------------
# The viser view


@pytest.fixture()
def inspector(frame):
    other = generate("mixed", 8, (320, 192))
    catalog = FrameCatalog({"field": lambda: frame})
    catalog.add("small", lambda: InspectFrame("small", other.image, Prediction(
        width=320, height=192, model_version="x", rows=[], intermediates=frame.inter)))
    served = ViserInspector(catalog, port=0)
    yield served
    served.stop()


def test_viser_binds_loopback_and_its_controls_change_the_scene(inspector, frame):
    from rowdetr.inspect.viser_view import ClientView

    assert inspector.server.get_host() == "127.0.0.1"
    view = ClientView(inspector.server.scene, inspector.server.gui, inspector.catalog, threshold=0.5,
                      initial_image="field")
    M, heads, L, P = frame.inter.attention_weights.shape
    final = frame.inter.layer_scores[-1]
    assert view.stage.value == stage_names(frame.num_layers)[-1]
    assert view.counts["queries"] == int((final >= 0.5).sum()) >= 1
    assert view._image_shown == "field"
    assert {"/curves", "/sampler/points", "/sampler/offsets"} - set(view.nodes) == set()

    view.threshold.value = 0.0  # every query
    assert view.counts["queries"] == M
    assert view.counts["attention_points"] == M * heads * L * P
    assert view.nodes["/curves"].points.shape == (M * (CURVE_SAMPLES - 1), 2, 3)
    view.threshold.value = 1.0  # none
    assert view.counts["queries"] == 0
    assert "/curves" not in view.nodes
    assert not [n for n in view.nodes if n.startswith("/attention")]

    view.threshold.value = 0.0
    view.stage.value = ENCODER_STAGE  # proposals: no sampler, no attention
    assert view.counts["curves"] == M
    assert view.counts["attention_points"] == 0
    view.stage.value = stage_names(frame.num_layers)[1]  # decoder layer 0: its own attention points
    layer0 = [n for n in view.nodes if n.startswith("/attention/level_0/")]
    sizes0 = {n: view.nodes[n].point_size for n in layer0}
    assert layer0
    assert view.counts["attention_points"] == M * heads * L * P

    one = next(o for o in view.query.options if o.startswith("q"))
    view.query.value = one  # one query, whatever its score
    assert view.selected_query() == int(one[1:].split()[0])
    assert view.counts["queries"] == 1
    assert view.counts["attention_points"] == heads * L * P
    view.query.value = "all"

    view.levels[0].value = False
    assert not [n for n in view.nodes if n.startswith("/attention/level_0/")]
    assert view.counts["attention_points"] == M * heads * (L - 1) * P
    view.levels[0].value = True
    view.point_scale.value = 2.0
    for name, size in sizes0.items():
        assert view.nodes[name].point_size == pytest.approx(2 * size)
    # bigger weight bucket, bigger points
    buckets = sorted((int(n.rsplit("w", 1)[1]), view.nodes[n].point_size) for n in layer0)
    assert [s for _, s in buckets] == sorted(s for _, s in buckets)

    view.image.value = "small"
    assert view._image_shown == "small"
    assert view.query.value == "all"


def test_viser_gives_each_browser_tab_its_own_state(inspector, frame, tmp_path):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        try:
            pages = [browser.new_page(viewport={"width": 1280, "height": 720}) for _ in range(2)]
            for page in pages:
                page.goto(inspector.url)
            deadline = time.monotonic() + 30
            while len(inspector.views) < 2 and time.monotonic() < deadline:
                time.sleep(0.1)
            assert len(inspector.views) == 2, f"{len(inspector.views)} of 2 pages connected within 30 s"
            first, second = inspector.views.values()
            assert first is not second
            assert first.nodes["/curves"] is not second.nodes["/curves"]
            first.threshold.value = 0.0
            assert first.counts["queries"] == frame.num_queries
            assert second.counts["queries"] == int((frame.inter.layer_scores[-1] >= 0.5).sum())
            pages[0].get_by_text("RowDetr inspector").first.wait_for(timeout=20_000)
            if SCREENSHOTS:
                first.threshold.value = 0.5
                pages[0].add_style_tag(content=".mantine-Notifications-root { display: none !important; }")
                pages[0].wait_for_timeout(3000)
                pages[0].screenshot(path=str(Path(SCREENSHOTS) / "inspect_viser.png"))
        finally:
            browser.close()


# ------------------------------------------------------------------------------------------------
# The command line


def write_video(path: Path, frames: int, size: tuple[int, int] = (320, 192)) -> None:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10, size)
    assert writer.isOpened()
    for i in range(frames):
        writer.write(cv2.cvtColor(generate("mixed", 100 + i, size).image, cv2.COLOR_RGB2BGR))
    writer.release()


def frames_of(path: Path) -> dict[str, list[int]]:
    """entity -> the frame numbers it was logged at."""
    found: dict[str, list[int]] = defaultdict(list)
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if FRAME_TIMELINE in batch.schema.names:
            found[chunk.entity_path] += batch.column(FRAME_TIMELINE).to_pylist()
    return found


def test_predict_rerun_puts_images_and_every_nth_video_frame_on_the_timeline(tmp_path):
    video = tmp_path / "drive.avi"
    write_video(video, 10)
    assert len(list(video_frames(video, every=3))) == 4  # frames 0, 3, 6, 9
    image = tmp_path / "still.png"
    cv2.imwrite(str(image), cv2.cvtColor(generate("mixed", 1, (320, 192)).image, cv2.COLOR_RGB2BGR))
    rrd, out = tmp_path / "drive.rrd", tmp_path / "out"
    assert main(["predict", str(video), str(image), "--rerun", str(rrd), "--every", "3", "--out", str(out)]) == 0
    frames = frames_of(rrd)
    assert sorted(frames["/image"]) == [0, 1, 2, 3, 4]
    assert sorted(frames["/attention/level_2"]) == [0, 1, 2, 3, 4]
    assert sorted(p.stem for p in (out / "labels").iterdir()) == [f"drive_f{i:06d}" for i in (0, 3, 6, 9)] + ["still"]
    assert len(RrdReader(rrd).blueprints()) == 1


@pytest.mark.filterwarnings("ignore:RRD file has no footer")  # read while the sink still writes it
def test_predict_rerun_connect_streams_to_a_running_viewer(tmp_path):
    port = free_port()
    sunk = tmp_path / "sunk.rrd"
    home = tmp_path / "home"  # the rerun CLI writes an analytics config into $HOME on first start
    env = dict(os.environ, HOME=str(home), XDG_CONFIG_HOME=str(home / "c"), XDG_DATA_HOME=str(home / "d"))
    sink = subprocess.Popen([str(rerun_executable()), "--serve-grpc", "--bind", "127.0.0.1", "--port", str(port),
                             "--save", str(sunk)], env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        image = tmp_path / "one.png"
        cv2.imwrite(str(image), cv2.cvtColor(generate("mixed", 2, (320, 192)).image, cv2.COLOR_RGB2BGR))
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                with socket.create_connection(("127.0.0.1", port), timeout=0.5):
                    break
            except OSError:
                time.sleep(0.1)
        assert main(["predict", str(image), "--rerun-connect", f"127.0.0.1:{port}"]) == 0
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline and "/attention/level_0" not in _safe_frames(sunk):
            time.sleep(0.2)
    finally:
        sink.terminate()
        sink.wait(10)
    assert _safe_frames(sunk)["/image"] == [0]


def _safe_frames(path: Path) -> dict[str, list[int]]:
    try:
        return frames_of(path) if path.exists() and path.stat().st_size else {}
    except Exception:  # noqa: BLE001 - still being written
        return {}


def test_predict_needs_an_output_and_a_loopback_style_address(tmp_path, capsys):
    image = tmp_path / "one.png"
    cv2.imwrite(str(image), generate("mixed", 2, (320, 192)).image)
    assert main(["predict", str(image)]) == 2
    assert "--rerun" in capsys.readouterr().err
    assert main(["predict", str(image), "--rerun-connect", "nonsense"]) == 2
    assert main(["predict", str(image), "--rerun", str(tmp_path / "x.rrd"), "--every", "0"]) == 2
    assert main(["inspect", str(image)]) == 2
    assert "--viser" in capsys.readouterr().err
    assert main(["inspect", "--viser", "--host", "0.0.0.0", str(image)]) == 2


def test_inspect_viser_command_serves_on_loopback(tmp_path):
    image = tmp_path / "one.png"
    cv2.imwrite(str(image), generate("mixed", 2, (320, 192)).image)
    port = free_port()
    process = subprocess.Popen([sys.executable, "-m", "rowdetr.cli", "inspect", "--viser", "--port", str(port),
                                str(image)], cwd=ROOT, env=dict(os.environ, OMP_NUM_THREADS="1"),
                               stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60
        answer = None
        while time.monotonic() < deadline and process.poll() is None:
            try:
                answer = httpx.get(f"http://127.0.0.1:{port}/", timeout=1.0)
                break
            except httpx.TransportError:
                time.sleep(0.2)
        assert answer is not None, process.stdout.read() if process.poll() else ""
        assert answer.status_code == 200
    finally:
        process.terminate()
        process.wait(10)
