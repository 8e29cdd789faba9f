"""The rerun web viewer's files (index.html, the JS glue and the Wasm), from the installed rerun-sdk.

The rerun-sdk wheel carries the web viewer inside its binaries, not as loose files, and its own
`serve_web_viewer()` listens on every interface. So, once per rerun version, we run the wheel's own
`rerun` CLI bound to 127.0.0.1 on free ports, read the viewer's files from it, stop it, and keep the
files in a cache folder; our server then serves them itself. Nothing is downloaded: the files are
the installed package's, and the only listener lives for a few seconds on loopback.

index.html gets three edits: the analytics switch is turned off, the Google Fonts links are
dropped (the page then uses a local font; nothing leaves the machine), and its debug logging is
silenced: the Wasm's log level is built in, and its shader compiler writes tens of thousands of
debug lines to the console a minute, which slows the page and buries real messages.
"""

from __future__ import annotations

import gzip
import os
import re
import shutil
import socket
import subprocess
import tempfile
import threading
import time
import urllib.error
import urllib.request
from pathlib import Path

# What the viewer's index.html loads (the viewer answers 404 for anything else).
VIEWER_FILES = ("index.html", "re_viewer.js", "re_viewer_bg.wasm", "favicon.ico", "apple-touch-icon.png", "sw.js")
GZIPPED = ("re_viewer.js", "re_viewer_bg.wasm")  # also kept as NAME.gz, for clients that accept gzip
START_TIMEOUT_S = 60.0
_lock = threading.Lock()


class ViewerAssetsError(RuntimeError):
    """The installed rerun-sdk could not give us its web viewer."""


def rerun_version() -> str:
    from importlib.metadata import version

    return version("rerun-sdk")


def cache_root() -> Path:
    """$ROWDETR_CACHE_DIR, else $XDG_CACHE_HOME/rowdetr, else ~/.cache/rowdetr."""
    if os.environ.get("ROWDETR_CACHE_DIR"):
        return Path(os.environ["ROWDETR_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "rowdetr"


def rerun_executable() -> Path:
    """The `rerun` CLI binary that ships in the rerun-sdk wheel."""
    try:
        import rerun_cli

        candidate = Path(rerun_cli.__file__).parent / "rerun"
        if candidate.is_file():
            return candidate
    except ImportError:
        pass
    found = shutil.which("rerun")
    if found is None:
        raise ViewerAssetsError("the rerun CLI is not installed (pip install rerun-sdk)")
    return Path(found)


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _get(url: str, timeout: float = 60.0) -> bytes:
    with urllib.request.urlopen(url, timeout=timeout) as response:  # noqa: S310 - loopback only
        return response.read()


#: The first script of the viewer's page: console.debug does nothing (warnings and errors still show).
QUIET_DEBUG = "<script>console.debug = function () {};</script>"
#: Bumped when patch_index changes, so a viewer extracted with an earlier patch is extracted again.
PATCH_LEVEL = 2


def patch_index(html: str) -> str:
    """Analytics off; no fonts from the network; no debug logging."""
    html = re.sub(r"<head>", lambda head: head.group(0) + QUIET_DEBUG, html, count=1)
    off = '<meta name="rerun-analytics" content="off" />'
    html = re.sub(r'<meta name="rerun-analytics" content="[^"]*"\s*/?>', off, html)
    html = re.sub(r'<link[^>]*rel="preconnect"[^>]*>\s*', "", html)
    return re.sub(r'<link\s+href="https://fonts\.googleapis\.com[^>]*>\s*', "", html)


def _extract(target: Path) -> None:
    """Run the wheel's rerun CLI on loopback and copy its viewer files into `target` (atomically)."""
    web_port, grpc_port = _free_port(), _free_port()
    with tempfile.TemporaryDirectory(prefix="rowdetr-rerun-") as home:
        # The CLI writes an analytics config on first run: keep it in the throw-away home.
        env = dict(os.environ, HOME=home, XDG_CONFIG_HOME=f"{home}/config", XDG_DATA_HOME=f"{home}/data",
                   XDG_CACHE_HOME=f"{home}/cache")
        command = [str(rerun_executable()), "--serve-web", "--bind", "127.0.0.1", "--web-viewer-port", str(web_port),
                   "--port", str(grpc_port)]
        process = subprocess.Popen(command, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                   stderr=subprocess.DEVNULL, env=env)
        try:
            base = f"http://127.0.0.1:{web_port}/"
            deadline = time.monotonic() + START_TIMEOUT_S
            while True:
                try:
                    index = _get(base, timeout=5.0)
                    break
                except (urllib.error.URLError, ConnectionError, TimeoutError) as error:
                    if process.poll() is not None or time.monotonic() > deadline:
                        raise ViewerAssetsError(f"the rerun CLI did not serve its web viewer ({error})") from error
                    time.sleep(0.2)
            staging = Path(tempfile.mkdtemp(prefix=".staging-", dir=target.parent))
            try:
                (staging / "index.html").write_text(patch_index(index.decode("utf-8")))
                for name in VIEWER_FILES[1:]:
                    data = _get(base + name)
                    (staging / name).write_bytes(data)
                    if name in GZIPPED:
                        (staging / f"{name}.gz").write_bytes(gzip.compress(data, compresslevel=6, mtime=0))
            except BaseException:
                shutil.rmtree(staging, ignore_errors=True)
                raise
        finally:
            process.terminate()
            try:
                process.wait(10)
            except subprocess.TimeoutExpired:
                process.kill()
                process.wait()
    try:
        staging.rename(target)
    except OSError:  # another process got there first
        shutil.rmtree(staging, ignore_errors=True)
        if not (target / "index.html").is_file():
            raise


def viewer_dir(root: Path | None = None) -> Path:
    """The folder holding this rerun version's web viewer files, extracting them on first use (seconds)."""
    target = (root or cache_root()) / f"rerun-web-viewer-{rerun_version()}-p{PATCH_LEVEL}"
    if all((target / name).is_file() for name in VIEWER_FILES):
        return target
    with _lock:
        if not all((target / name).is_file() for name in VIEWER_FILES):
            target.parent.mkdir(parents=True, exist_ok=True)
            if target.exists():  # incomplete: start over
                shutil.rmtree(target)
            _extract(target)
    return target
