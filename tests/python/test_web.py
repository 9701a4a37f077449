"""The live page (`--metrics-listen` serves `/`), in a real browser: Debian's headless
Chromium driven by Playwright against the real server with sessions that train. Checks the
DOM (sessions listed, a session's charts update after a round), auth (the page asks for a
token and shows only that token's sessions), and keeps screenshots in target/test-artifacts/."""

from __future__ import annotations

import json
import shutil
import urllib.error
import urllib.request

import numpy as np
import pytest
from playwright.sync_api import expect, sync_playwright

import reward_critic as rc
from conftest import REPO, Server
from podman import free_port

ARTIFACTS = REPO / "target" / "test-artifacts"
CHROMIUM = "/usr/bin/chromium"
# Chromium on a closed network: no background connections (they are refused, many at a time).
CHROMIUM_ARGS = ["--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run", "--disable-background-networking",
                 "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def browser():
    if shutil.which(CHROMIUM) is None:
        pytest.fail(f"{CHROMIUM} is missing: scripts/test installs Debian's chromium")
    with sync_playwright() as p:
        b = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        yield b
        b.close()


def batch(seed: int, n: int = 300):
    rng = np.random.default_rng(seed)
    obs, acts = rng.normal(size=(n, 3)).astype(np.float32), rng.normal(size=(n, 1)).astype(np.float32)
    return obs, acts, np.where(rng.random(n) < 0.3, -1.0, 1.0).astype(np.float32)


def get(url: str, token: str | None = None) -> tuple[int, str]:
    req = urllib.request.Request(url, headers={"Authorization": f"Bearer {token}"} if token else {})
    try:
        with urllib.request.urlopen(req, timeout=5) as r:
            return r.status, r.read().decode()
    except urllib.error.HTTPError as e:
        return e.code, e.read().decode()


def test_the_page_lists_sessions_and_its_charts_follow_the_rounds(tmp_path, browser):
    port = free_port()
    server = Server(tmp_path / "data", "--metrics-listen", f"127.0.0.1:{port}")
    url = f"http://127.0.0.1:{port}"
    try:
        with rc.Client(server.address) as client:
            a = client.create_session(3, 1, method="gdrc", bins="candidates", candidates=[2, 3, 4], hidden=(16,), train_steps=10)
            b = client.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,), train_steps=5)
            a.correct(*batch(0))
            page = browser.new_page(viewport={"width": 1400, "height": 1000})
            page.goto(url + "/")
            rows = page.locator("#sessions tbody tr[data-id]")
            expect(rows).to_have_count(2)
            assert set(rows.evaluate_all("rs => rs.map(r => r.dataset.id)")) == {a.id, b.id}
            page.locator(f'tr[data-id="{a.id}"]').click()
            detail = page.locator(f'#detail[data-session="{a.id}"]')
            expect(detail).to_have_attribute("data-rounds", "1")
            expect(page.locator("#chart-changed")).to_have_attribute("data-points", "1")
            expect(page.locator("#chart-ce")).to_have_attribute("data-points", "3")  # 3 candidates x 1 round
            page.screenshot(path=str(ARTIFACTS / "web-session-round1.png"), full_page=True)

            # Two more rounds while the page is open: it follows them without a reload.
            a.correct(*batch(1))
            a.correct(*batch(2))
            expect(detail).to_have_attribute("data-rounds", "3", timeout=10_000)
            expect(page.locator("#chart-changed")).to_have_attribute("data-points", "3")
            expect(page.locator(f'tr[data-id="{a.id}"]')).to_have_attribute("data-rounds", "3")
            # The critic's self-check, as the stats give it.
            check = a.stats().self_check
            assert check is not None and check.held_out
            expect(page.locator("#facts")).to_contain_text(f"{100 * check.agreement:.1f}% vs base {100 * check.base_rate:.1f}%")
            # The panels follow the method: an ensemble of candidates shows its votes and the
            # self-check (agreement and base rate, 3 rounds each), and no lattice.
            expect(page.locator("#chart-check")).to_have_attribute("data-points", "6")
            expect(page.locator("#chart-votes")).to_be_visible()
            expect(page.locator("#chart-lattice")).to_be_hidden()
            ARTIFACTS.mkdir(parents=True, exist_ok=True)
            page.screenshot(path=str(ARTIFACTS / "web-session.png"), full_page=True)

            # GDRC on the lattice (the default) shows its spacing, not the ensemble's votes.
            lattice = client.create_session(3, 1, method="gdrc", hidden=(16,), train_steps=5)
            lattice.correct(*batch(3))
            page.reload()
            page.locator(f'tr[data-id="{lattice.id}"]').click()
            expect(page.locator(f'#detail[data-session="{lattice.id}"]')).to_have_attribute("data-rounds", "1")
            expect(page.locator("#chart-lattice")).to_be_visible()
            expect(page.locator("#chart-votes")).to_be_hidden()
            page.close()
        # The same listener still serves Prometheus.
        status, text = get(url + "/metrics")
        assert status == 200 and "reward_critic_training_rounds_total" in text
    finally:
        server.stop()


def test_with_auth_the_page_asks_for_a_token_and_shows_only_its_sessions(tmp_path, browser):
    (tmp_path / "tokens").write_text("alpha-token\nbeta-token\n")
    port = free_port()
    server = Server(tmp_path / "data", "--auth-token-file", str(tmp_path / "tokens"), "--metrics-listen", f"127.0.0.1:{port}")
    url = f"http://127.0.0.1:{port}"
    try:
        with rc.Client(server.address, token="alpha-token") as alpha, rc.Client(server.address, token="beta-token") as beta:
            mine = alpha.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,), train_steps=5)
            mine.correct(*batch(0))
            theirs = beta.create_session(3, 1, method="drc", n_bins=2, reward_range=(-2, 2), hidden=(8,), train_steps=5)
            theirs.correct(*batch(1))

        # The JSON behind the page: no token, 401; another token's session, 404 (as if absent).
        assert get(url + "/api/sessions")[0] == 401
        assert get(url + f"/api/sessions/{theirs.id}", "alpha-token")[0] == 404
        listed = json.loads(get(url + "/api/sessions", "alpha-token")[1])
        assert listed["auth"] is True and [s["id"] for s in listed["sessions"]] == [mine.id]
        assert get(url + "/metrics")[0] == 200, "Prometheus scrapes need no token"

        page = browser.new_page(viewport={"width": 1400, "height": 900})
        page.goto(url + "/")
        expect(page.locator("#login")).to_be_visible()
        page.fill("#token", "wrong-token")
        page.click("#login-button")
        expect(page.locator("#login-error")).to_have_text("That token is not accepted.")
        page.fill("#token", "alpha-token")
        page.click("#login-button")
        rows = page.locator("#sessions tbody tr[data-id]")
        expect(rows).to_have_count(1)
        expect(rows.first).to_have_attribute("data-id", mine.id)
        assert theirs.id not in page.content()
        # Asking for another token's session by its id shows nothing of it.
        page.goto(url + f"/#session={theirs.id}")
        page.wait_for_timeout(1500)
        assert page.locator("#detail").is_hidden() and theirs.id not in page.content()
        page.screenshot(path=str(ARTIFACTS / "web-auth.png"), full_page=True)
        page.close()
    finally:
        server.stop()
