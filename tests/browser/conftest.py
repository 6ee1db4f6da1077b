"""Browser tests: Playwright (Python) driving Debian's Chromium against a real
``station serve`` started as a subprocess on a free port with its own data folder.

Screenshots of each step go to test-artifacts/screenshots/ (gitignored).
"""

from __future__ import annotations

import contextlib
import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace

import httpx
import pytest

CHROMIUM = Path("/usr/bin/chromium")
REPO = Path(__file__).resolve().parents[2]
SHOTS = REPO / "test-artifacts" / "screenshots"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
]
VIEWPORT = {"width": 1280, "height": 800}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        if "tests/browser/" in str(item.fspath).replace(os.sep, "/"):
            item.add_marker(pytest.mark.browser)
            if not CHROMIUM.exists():
                item.add_marker(
                    pytest.mark.skip(
                        reason=f"{CHROMIUM} is missing: install Debian's chromium "
                        "(apt-get install chromium) to run the browser tests"
                    )
                )


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class Station:
    """A running ``station serve``: its base URL, its data folder and its log."""

    url: str
    data_dir: Path
    log_path: Path
    proc: subprocess.Popen = field(repr=False)
    token: str | None = None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-4000:]

    def api(self, method: str, path: str, **kw: object) -> httpx.Response:
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        return httpx.request(method, self.url + path, headers=headers, timeout=10, **kw)


def start_station(
    tmp: Path, token: str | None = None, extra_env: dict[str, str] | None = None
) -> Station:
    port = free_port()
    data = tmp / "data"
    data.mkdir(parents=True, exist_ok=True)
    env = {**os.environ, "STATION_DATA_DIR": str(data), "PYTHONUNBUFFERED": "1"}
    env.pop("STATION_TOKEN", None)
    if token:
        env["STATION_TOKEN"] = token
    env.update(extra_env or {})
    log_path = tmp / "station.log"
    log = log_path.open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", "station", "serve", "--host", "127.0.0.1", "--port", str(port)],
        cwd=REPO,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    station = Station(f"http://127.0.0.1:{port}", data, log_path, proc, token)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"station serve exited with {proc.returncode}:\n{station.log()}")
        with contextlib.suppress(httpx.HTTPError):
            if httpx.get(station.url + "/healthz", timeout=1).status_code < 500:
                return station
        time.sleep(0.1)
    stop_station(station)
    raise RuntimeError(f"station serve did not answer within 30 s:\n{station.log()}")


def stop_station(station: Station) -> None:
    station.proc.terminate()
    try:
        station.proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        station.proc.kill()
        station.proc.wait(timeout=5)


#: the token of the shared station: every test's mutating requests go through the Bearer path
TOKEN = "bench-token-1234"


@pytest.fixture(scope="module")
def station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Station]:
    s = start_station(tmp_path_factory.mktemp("station"), token=TOKEN)
    yield s
    stop_station(s)


@pytest.fixture(scope="session")
def station_tools() -> SimpleNamespace:
    """``start(tmp, token=)`` / ``stop(station)`` / ``token`` for a test that restarts a
    station itself (same data folder: a restart), without importing this conftest."""
    return SimpleNamespace(start=start_station, stop=stop_station, token=TOKEN)


@pytest.fixture
def own_station(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Station]:
    """A station of this test alone (e.g. to stop it in mid-session)."""
    s = start_station(tmp_path_factory.mktemp("own"), token=TOKEN)
    yield s
    if s.proc.poll() is None:
        stop_station(s)


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    # module scope: Playwright's sync API keeps an event loop running on this
    # thread while it is open, which would break later tests calling asyncio.run()
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        yield b
        b.close()


class Shots:
    """Numbered screenshots of one test: test-artifacts/screenshots/<test>-<n>-<step>.png."""

    def __init__(self, page: object, test: str) -> None:
        self.page = page
        self.test = test
        self.n = 0
        SHOTS.mkdir(parents=True, exist_ok=True)
        for old in SHOTS.glob(f"{test}-*.png"):
            old.unlink()

    def __call__(self, step: str) -> Path:
        self.n += 1
        path = SHOTS / f"{self.test}-{self.n:02d}-{step}.png"
        self.page.screenshot(path=str(path))  # type: ignore[attr-defined]
        return path


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo) -> object:
    report = yield
    if report.when == "call":
        item.call_failed = report.failed  # type: ignore[attr-defined]
    return report


def _new_page(
    browser: object, request: pytest.FixtureRequest, token: str | None
) -> Iterator[object]:
    context = browser.new_context(viewport=VIEWPORT)  # type: ignore[attr-defined]
    if token:
        # as if the operator had already given the station's token in this tab
        context.add_init_script(f"sessionStorage.setItem('station.token', {token!r});")
    # every step the page shows, with its text at that moment, even if it lasts
    # only a frame (a fast device clock can finish the warm-up in a second)
    context.add_init_script(
        """
        window.__viewsSeen = [];
        new MutationObserver((records) => {
          for (const r of records) {
            const el = r.target;
            if (el.classList && el.classList.contains('view') && !el.hidden) {
              const chip = document.querySelector('#device-chip');
              window.__viewsSeen.push({view: el.dataset.view, text: el.innerText.slice(0, 400),
                                       device: chip && !chip.hidden ? chip.innerText : ''});
            }
          }
        }).observe(document, {attributes: true, attributeFilter: ['hidden'], subtree: true});
        // every banner title shown, so a test that waits for one banner can say
        // which others came and went before it (a slow poll, a 401)
        window.__bannersSeen = [];
        document.addEventListener('DOMContentLoaded', () => {
          const title = document.querySelector('#banner-title');
          if (!title) return;
          new MutationObserver(() => {
            const t = title.textContent;
            const seen = window.__bannersSeen;
            if (t && seen[seen.length - 1] !== t) seen.push(t);
          }).observe(title, {childList: true, characterData: true, subtree: true});
        });
        """
    )
    pg = context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.set_default_timeout(20_000)
    pg.errors = errors  # type: ignore[attr-defined]
    pg.shots = Shots(pg, request.node.name.replace("[", "-").replace("]", ""))  # type: ignore[attr-defined]
    yield pg
    if getattr(request.node, "call_failed", False):
        with contextlib.suppress(Exception):
            pg.shots("FAILED")  # type: ignore[attr-defined]
    context.close()
    assert not errors, f"JavaScript errors on the page: {errors}"


@pytest.fixture
def page(browser: object, request: pytest.FixtureRequest) -> Iterator[object]:
    """A fresh 1280×800 page that knows the station's token; JavaScript errors fail the test."""
    yield from _new_page(browser, request, TOKEN)


@pytest.fixture
def page_without_token(browser: object, request: pytest.FixtureRequest) -> Iterator[object]:
    """A fresh 1280×800 page whose operator has not given the token yet."""
    yield from _new_page(browser, request, None)
