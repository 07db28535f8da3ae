"""The dashboard in real headless Chromium, against a ground station fed by simulated drones.

The tests share one mission and one page (``conftest``) and run in this file's order: the
page and its redraws, a command without the token, the screenshot, a level the station
refuses, a fleet-wide command dismissed, then a drone landed from the page and sent off again.
"""

from __future__ import annotations

import time

import pytest

from .conftest import ARTIFACTS, DRONES, TOKEN, Mission

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

# the map canvas: a checksum of its pixels and how many are the grey of "no φ yet"
MAP_PIXELS = """() => {
  const c = document.querySelector('#map'), d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
  let sum = 0, grey = 0;
  for (let i = 0; i < d.length; i += 4) {
    sum = (sum * 31 + d[i] + 7 * d[i + 1] + 13 * d[i + 2]) % 1000000007;
    if (d[i] === 40 && d[i + 1] === 40 && d[i + 2] === 40) grey++;
  }
  return {sum, grey};
}"""


def counters(page) -> dict[str, int]:
    return page.evaluate("() => ({frames: +document.body.dataset.frames, blocks: +(document.body.dataset.blocks || 0), "
                         "points: window.gwChart ? window.gwChart.data[0].length : 0})")


def test_the_page_shows_every_drone_and_redraws_the_map_and_the_chart(page) -> None:
    page.wait_for_function(f"() => document.querySelectorAll('#drones tbody tr').length === {DRONES}", timeout=20_000)
    page.wait_for_function("() => +(document.body.dataset.blocks || 0) > 0", timeout=10_000)
    page.wait_for_timeout(2500)  # the snapshot or the round robin of tiles has painted every cell
    before, pixels = counters(page), page.evaluate(MAP_PIXELS)
    assert pixels["grey"] == 0, pixels  # no cell left without φ: every block decoded
    page.wait_for_timeout(2000)
    after, pixels_after = counters(page), page.evaluate(MAP_PIXELS)
    assert after["frames"] - before["frames"] >= 6, (before, after)  # pushed at 5 Hz, one redraw each
    assert after["blocks"] > before["blocks"], (before, after)
    assert after["points"] > before["points"], (before, after)  # J(t) grows
    assert pixels_after["sum"] != pixels["sum"]  # φ and the drones moved
    assert page.text_content("#link") == "live"
    assert page.locator("#g-J").text_content() not in ("", "–")
    for k in range(1, DRONES + 1):
        assert page.locator(f'#drones tr[data-drone="d{k}"]').count() == 1


def test_a_command_without_the_token_is_refused(page, mission: Mission) -> None:
    api = mission.url + "api/command"
    body = {"verb": "land", "drone": "d1", "operator": "tester"}
    assert page.request.post(api, data=body).status == 401
    assert page.request.post(api, data=body, headers={"Authorization": "Bearer not-the-token"}).status == 401
    assert page.request.post(api, data=body, headers={"Authorization": TOKEN}).status == 401  # no scheme
    # the page's own button, with a wrong token kept
    page.fill("#token", "wrong")
    page.click("#token-save")
    page.click('#drones tr[data-drone="d1"] button[data-verb="land"]')
    page.wait_for_function("() => document.querySelector('#cmd-status').textContent.includes('refused')", timeout=5000)
    page.wait_for_selector('#log li[data-kind="refused"]', timeout=5000)
    assert page.locator('#log li[data-kind="command"]').count() == 0  # nothing went out


def test_a_screenshot_is_saved_as_an_artefact(page) -> None:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    out = ARTIFACTS / "dashboard.png"
    out.unlink(missing_ok=True)
    page.screenshot(path=str(out), full_page=True)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000


def use_token(page) -> None:
    page.fill("#token", TOKEN)
    page.fill("#operator", "tester")
    page.click("#token-save")


def test_a_level_above_J_ub_is_kept_from_the_fleet_and_the_page_says_so(page) -> None:
    """The station refuses γ above what the searching team can hold (unless forced): the page
    sees γ unchanged in the globals and says why."""
    page.wait_for_function("() => Number.isFinite(parseFloat(document.querySelector('#g-Jub').textContent))", timeout=45_000)
    use_token(page)
    before = page.text_content("#g-gamma")
    page.fill("#gamma", "-0.05")  # J_ub is below −1 for two searchers on this field
    page.once("dialog", lambda dialog: dialog.accept())
    page.click("#gamma-form button[type=submit]")
    page.wait_for_selector('#log li[data-kind="command"]:has-text("set_gamma γ = -0.05 by tester")', timeout=5000)
    # the page says so on the first globals 2 s after the command; a CI run under load waited more than 8 s for them
    page.wait_for_function("() => document.querySelector('#cmd-status').textContent.includes('kept')", timeout=30_000)
    assert "above J_ub" in page.text_content("#cmd-status")
    assert page.text_content("#g-gamma") == before
    # and the station's own words, from its record
    page.wait_for_selector('#log li[data-kind="refused"]:has-text("station: γ = -0.05 by tester: above J_ub")', timeout=5000)


def test_a_fleet_wide_command_asks_first(page) -> None:
    commands = page.locator('#log li[data-kind="command"]').count()
    page.once("dialog", lambda dialog: dialog.dismiss())
    page.click('button[data-verb="return_all"]')
    page.wait_for_timeout(1000)
    assert page.locator('#log li[data-kind="command"]').count() == commands  # dismissed: nothing sent


def test_with_the_token_a_drone_lands_and_the_page_shows_it(page) -> None:
    row = '#drones tr[data-drone="d1"]'
    page.wait_for_selector(f'{row}[data-fsm="airborne"]', timeout=45_000)
    use_token(page)
    sent = time.time()
    page.click(f'{row} button[data-verb="land"]')
    page.wait_for_function("() => document.querySelector('#cmd-status').textContent.includes('sent')", timeout=5000)
    # the command as the mission saw it, its ack from d1's companion, and d1 going down
    page.wait_for_selector('#log li[data-kind="command"]:has-text("land d1 by tester")', timeout=5000)
    page.wait_for_selector('#log li[data-kind="ack"]:has-text("d1: land by tester done")', timeout=15_000)
    page.wait_for_selector(f'{row}[data-fsm="landing"], {row}[data-fsm="idle"]', timeout=30_000)
    page.wait_for_selector(f'{row}[data-fsm="idle"]', timeout=40_000)
    assert time.time() - sent < 80
    # and back into Algorithm 1's cycle (charging first unless full)
    page.click(f'{row} button[data-verb="take_off"]')
    page.wait_for_selector('#log li[data-kind="ack"]:has-text("d1: take_off by tester done")', timeout=15_000)
    page.wait_for_selector(f'{row}:not([data-fsm="idle"])', timeout=15_000)
