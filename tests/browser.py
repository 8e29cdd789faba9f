"""Headless Chromium for the browser tests and bench/ui.py: Debian's /usr/bin/chromium, never a download.

`launch_chromium(playwright)` starts it with the arguments these machines need (no sandbox as root, no
GPU, nothing that phones home); `browser_type_launch_args` gives pytest-playwright's own fixtures the
same, so a test that asks for its `page` fixture gets this browser too.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
    "--disable-background-networking", "--disable-component-update", "--disable-sync",
]


def launch_args() -> dict:
    return {"executable_path": CHROMIUM, "args": list(CHROMIUM_ARGS), "headless": True}


def launch_chromium(playwright):
    return playwright.chromium.launch(**launch_args())


@pytest.fixture(scope="session")
def browser_type_launch_args(browser_type_launch_args):
    """pytest-playwright's fixture, pointed at Debian's Chromium."""
    return {**browser_type_launch_args, **launch_args()}


# In-page helpers (JavaScript), shared by the tests and the benchmark.

#: Screen position of a point `fraction` along a row's drawn curve: [x, y].
CURVE_POINT_JS = """([rowId, fraction]) => {
  const path = document.querySelector(`[data-row-id="${rowId}"] .curve`);
  const p = path.getPointAtLength(path.getTotalLength() * fraction);
  const m = path.getScreenCTM();
  return [p.x * m.a + p.y * m.c + m.e, p.x * m.b + p.y * m.d + m.f];
}"""

#: In-page function: the screen point of a row's vertex, from its handle's image coordinates. Rows not
#: selected hide their handles (they draw dots), so the handle's own box cannot say where it is.
VERTEX_SCREEN_FN = """(rowId, index) => {
  const g = document.querySelector(`svg.canvas [data-row-id="${rowId}"]`);
  const c = g && g.querySelector(`[data-vertex-index="${index}"]`);
  if (!c) return null;
  const m = g.querySelector('.curve').getScreenCTM();
  const [x, y] = [c.cx.baseVal.value, c.cy.baseVal.value];
  return [x * m.a + y * m.c + m.e, x * m.b + y * m.d + m.f];
}"""

#: What is under a screen point: {rowId, vertex} of the row / handle there, or nulls. On a row's dots the
#: vertex is the dot nearest the point, as the editor takes it.
HIT_JS = f"""([x, y]) => {{
  const screenOf = {VERTEX_SCREEN_FN};
  const target = document.elementFromPoint(x, y);
  const row = target && target.closest('[data-row-id]');
  const handle = target && target.closest('[data-vertex-index]');
  let vertex = handle ? Number(handle.dataset.vertexIndex) : null;
  if (row && target.classList.contains('dots')) {{
    const distances = Array.from(row.querySelectorAll('[data-vertex-index]'), (c, i) => {{
      const [vx, vy] = screenOf(row.dataset.rowId, i);
      return Math.hypot(vx - x, vy - y);
    }});
    vertex = distances.indexOf(Math.min(...distances));
  }}
  return {{rowId: row ? row.dataset.rowId : null, vertex,
          hit: Boolean(target && target.classList.contains('hit'))}};
}}"""

#: Screen centre of a vertex handle: [x, y].
VERTEX_CENTER_JS = f"([rowId, index]) => ({VERTEX_SCREEN_FN})(rowId, index)"

#: A row's vertex handles as image pixels [[cx, cy], ...], in index order.
VERTICES_JS = """(rowId) => Array.from(
  document.querySelectorAll(`[data-row-id="${rowId}"] [data-vertex-index]`),
  (c) => [Number(c.getAttribute('cx')), Number(c.getAttribute('cy'))])"""


def log_in(context, server_url: str, token: str) -> None:
    """Log a browser context in the way the login form does (POST /api/login): it gets a session cookie."""
    response = context.request.post(f"{server_url}/api/login", data={"token": token})
    assert response.status == 200, response.text()


@contextlib.contextmanager
def logged_in_page(server_url: str, token: str, viewport: dict[str, int] | None = None) -> Iterator:
    """A page of a fresh headless Chromium, logged in to the server with `token`; the browser closes after."""
    from playwright.sync_api import sync_playwright

    with sync_playwright() as playwright:
        browser = launch_chromium(playwright)
        try:
            context = browser.new_context(viewport=viewport) if viewport else browser.new_context()
            log_in(context, server_url, token)
            yield context.new_page()
        finally:
            browser.close()
