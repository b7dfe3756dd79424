"""The operator view's page in a real headless browser (Playwright driving Debian's Chromium) against a running
twin and runtime over OPC UA on 127.0.0.1: new scans reach the profile and the heat map, the operator switches
manual and back from the page, writes without a login and cross-site posts are refused, and the page asks
nothing of any address outside loopback.

One twin, runtime, view and browser for the module (they take a few seconds to start); every wait polls.
A missing browser is a failure, not a skip: scripts/ensure-test-deps installs it.
"""

from __future__ import annotations

import json
import os
from urllib.parse import urlparse

import numpy as np
import pytest

from papercd.runtime import load_history
from view_support import CHROMIUM, VIEW_PASSWORD, VIEW_USER, Machine, launch_chromium

LOOPBACK = {"127.0.0.1", "localhost", "[::1]", "::1"}
#: the bound of every wait (Playwright's own waits included): each returns as soon as its condition holds, so the
#: bound costs nothing on a quiet machine; on a loaded one a login, a scan or a redraw took longer than
#: Playwright's default 30 s (the test failed waiting, not checking)
WAIT = 120.0


@pytest.fixture(scope="module")
def machine(tmp_path_factory):
    assert os.path.exists(CHROMIUM), f"{CHROMIUM} is missing: run scripts/ensure-test-deps (apt-get install chromium)"
    from playwright.sync_api import sync_playwright

    m = Machine(tmp_path_factory.mktemp("view"), factor=40.0).start()  # a 20 s scan every 0.5 s
    pw = sync_playwright().start()
    browser = launch_chromium(pw)
    context = browser.new_context(viewport={"width": 1600, "height": 1000})
    context.set_default_timeout(WAIT * 1000)  # ms: page.wait_for_selector, click, fill, goto
    m.requests, m.outside = [], []
    attack_port = m.view_port + 1 if m.view_port < 65535 else m.view_port - 1
    m.attack_url = f"http://127.0.0.1:{attack_port}/attack.html"  # another port of the same site

    def route(r):
        url = r.request.url
        m.requests.append(url)
        host = urlparse(url).hostname or ""
        if url == m.attack_url:
            # the attacker's page, served by the interception (no server on that port): it posts a form to the
            # view's command endpoint; SameSite=Strict does not stop it (same site), the Origin check must
            r.fulfill(status=200, content_type="text/html", body=(
                f'<form id="f" method="POST" enctype="text/plain" action="{m.url}api/command">'
                '<input name=\'{"action":"mode","value":"manual","x":"\' value=\'"}\'></form>'
                '<script>document.getElementById("f").submit()</script>'))
        elif url.startswith(("data:", "blob:")) or host in LOOPBACK:
            r.continue_()
        else:
            m.outside.append(url)
            r.abort()

    context.route("**/*", route)
    page = context.new_page()
    page.on("pageerror", lambda e: m.requests.append(f"pageerror: {e}"))
    page.goto(m.url)
    _until(page, "() => !!(window.papercd && window.papercd.ready && window.papercd.state.seq !== null)")
    m.page, m.context = page, context
    yield m
    context.close()
    browser.close()
    pw.stop()
    m.stop()


def _until(page, js, timeout=WAIT):
    """Poll a JavaScript predicate (``() => bool``) until true. Playwright's wait_for_function compiles its
    predicate with eval inside the page, which the page's Content-Security-Policy forbids (as it should)."""
    import time

    end = time.monotonic() + timeout
    while not page.evaluate(js):
        if time.monotonic() > end:
            raise AssertionError(f"timed out waiting for {js}")
        page.wait_for_timeout(25)


def _no_outside_request(m):
    assert m.requests and not m.outside, m.outside
    assert not [r for r in m.requests if r.startswith("pageerror")], m.requests


def _shown(page):
    """What the page draws now: the profile, the heat map's rows and their scans, the mode box's text."""
    return page.evaluate("""() => {
        const p = document.getElementById('profile').data, h = window.papercd.heat;
        const cv = document.getElementById('heatmap-canvas');
        return {seq: window.papercd.state.seq, profile: Array.from(p[p.length - 1].y),
                heat_y: h.seqs, heat_last: h.newest, heat_canvas: [cv.width, cv.height, cv.clientWidth, cv.clientHeight],
                mode: document.getElementById('mode').textContent,
                status: document.getElementById('status').dataset.status};
    }""")


def test_a_new_scan_appears_in_the_profile_and_the_heat_map(machine):
    m, page = machine, machine.page
    before = _shown(page)
    _until(page, f"() => window.papercd.state.seq >= {before['seq'] + 2}")
    now = _shown(page)
    seq = now["seq"]
    assert now["heat_y"][-1] == seq and len(now["heat_y"]) > len(before["heat_y"])
    # painted: one canvas pixel per bin and scan, laid over the plot area
    w, h, cw, ch = now["heat_canvas"]
    assert (w, h) == (64, len(now["heat_y"])) and cw > 500 and ch > 100
    assert now["heat_y"] == sorted(now["heat_y"]) and before["heat_y"][-1] in now["heat_y"]
    # the drawn profile is the runtime's own CD profile of that scan (its history, float32 on the way)
    hist = load_history(m.tmp / "history.csv")
    cd = np.asarray(hist.set_index("seq").loc[seq, "cd"], dtype=np.float32)
    np.testing.assert_allclose(now["profile"], cd, rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(now["heat_last"], cd, rtol=1e-6, atol=1e-6)  # 64 bins: one column each
    assert now["mode"] == "AUTO" and now["status"] == "good"
    assert page.inner_text("#conn-badge") == "LIVE"
    _no_outside_request(m)


def test_writes_without_a_login_and_cross_site_posts_are_refused(machine):
    m, page = machine, machine.page
    # the page's own script, without a session: 401; a session without the CSRF token is tested below
    r = page.evaluate("""async () => (await fetch('/api/command', {method: 'POST',
        headers: {'Content-Type': 'application/json'}, body: JSON.stringify({action: 'mode', value: 'manual'})
        })).status""")
    assert r == 401
    # log in through the page's dialog
    page.click("#login-btn")
    page.fill("#login-user", VIEW_USER)
    page.fill("#login-password", VIEW_PASSWORD)
    page.click("#login-submit")
    page.wait_for_selector("#ops-actions:not([hidden])")
    assert page.inner_text("#user-name") == VIEW_USER
    missing_csrf = page.evaluate("""async () => (await fetch('/api/command', {method: 'POST',
        headers: {'Content-Type': 'application/json'}, body: JSON.stringify({action: 'mode', value: 'manual'})
        })).status""")
    assert missing_csrf == 403
    # a page of another origin on the same site posts a form while the operator is logged in: refused
    n = len(m.view.refused)
    attacker = m.context.new_page()
    attacker.goto(m.attack_url)
    m.wait_for(lambda: len(m.view.refused) > n, timeout=WAIT, what="the cross-site post to reach the view")
    path, status, reason = m.view.refused[-1]
    assert (path, status) == ("/api/command", 403) and "cross-site" in reason
    attacker.close()
    assert m.runtime.loop.mode.value == "auto" and not m.view.commands  # nothing reached the runtime
    _no_outside_request(m)


def test_manual_and_back_from_the_page(machine):
    m, page = machine, machine.page
    if page.is_visible("#login-btn"):  # logged in by the test before when it ran first on this worker
        page.click("#login-btn")
        page.fill("#login-user", VIEW_USER)
        page.fill("#login-password", VIEW_PASSWORD)
        page.click("#login-submit")
    page.wait_for_selector("#ops-actions:not([hidden])")
    loop = m.runtime.loop
    page.click("#btn-manual")
    m.wait_for(lambda: loop.mode.value == "manual", timeout=WAIT, what="manual mode at the runtime")
    u_at_switch = loop.u_manual.copy()
    _until(page, "() => document.getElementById('mode').textContent === 'MANUAL'")
    # bumpless: manual starts at the output the controller had
    np.testing.assert_array_equal(u_at_switch, loop.u)
    # the operator sets zones 3..6 to 1.5 (the others keep theirs); the runtime's output follows
    page.fill("#out-from", "3")
    page.fill("#out-to", "6")
    page.fill("#out-value", "1.5")
    page.click("#out-form button[type=submit]")
    want = u_at_switch.copy()
    want[2:6] = 1.5
    m.wait_for(lambda: np.array_equal(loop.u_manual, want), timeout=WAIT, what="the manual output at the runtime")
    # in manual the output is the operator's (through the beam's limit projection), the same every scan; the
    # page's actuator profile is the runtime's output
    seq0 = loop.last_seq
    m.wait_for(lambda: loop.last_seq is not None and loop.last_seq >= seq0 + 1, timeout=WAIT,
               what="a scan in manual")
    u1, seq1 = loop.u.copy(), loop.last_seq
    m.wait_for(lambda: loop.last_seq >= seq1 + 1, timeout=WAIT, what="a second scan in manual")
    np.testing.assert_allclose(loop.u, u1, rtol=0, atol=1e-12)  # the projection, to rounding
    assert np.all(u1[2:6] > np.delete(u1, range(2, 6)).max())  # the four zones set to 1.5 stand out
    _until(page, f"() => window.papercd.state.seq >= {seq1 + 1}")
    shown = page.evaluate("() => Array.from(document.getElementById('actuators').data[0].y)")
    np.testing.assert_allclose(shown, u1.astype(np.float32), rtol=1e-6, atol=1e-7)
    page.click("#btn-auto")
    m.wait_for(lambda: loop.mode.value == "auto", timeout=WAIT, what="auto mode at the runtime")
    _until(page, "() => document.getElementById('mode').textContent === 'AUTO'")
    # the runtime's audit log names the operator of each action; the page lists them
    audit = [json.loads(x) for x in (m.tmp / "audit.jsonl").read_text().splitlines()]
    mine = [(e["event"], e.get("new") if e["event"] == "mode" else None) for e in audit if e.get("user") == VIEW_USER]
    assert mine == [("mode", "manual"), ("manual_output", None), ("mode", "auto")]
    _until(page, "() => document.querySelectorAll('#event-list li[data-event=mode] .who').length >= 2")
    assert [c["action"] for c in m.view.commands] == ["mode", "manual_output", "mode"]
    _no_outside_request(m)


def test_the_replay_of_the_running_loops_history_follows_its_slider(machine):

    from papercd.view import ViewServer
    from runtime_support import free_port
    from view_support import view_config

    m = machine
    rep = ViewServer(view_config(port=free_port(), writes=False, replay={
        "history": str(m.tmp / "history.csv"), "audit_log": str(m.tmp / "audit.jsonl")}), base_dir=m.tmp)
    m.call(rep.start())
    try:
        page = m.context.new_page()
        page.goto(rep.url)
        _until(page, "() => !!(window.papercd && window.papercd.ready)")
        n = len(rep.replay.seq)
        assert page.inner_text("#conn-badge") == "REPLAY" and page.is_hidden("#ops")  # no operator actions
        k = n // 2
        page.evaluate(f"""() => {{ const s = document.getElementById('slider'); s.value = {k};
                                  s.dispatchEvent(new Event('input')); }}""")
        seq = int(rep.replay.seq[k])
        _until(page, f"() => window.papercd.state.seq === {seq}")
        prof = page.evaluate("() => { const p = document.getElementById('profile').data; "
                             "return Array.from(p[p.length - 1].y); }")
        hist = load_history(m.tmp / "history.csv").set_index("seq")
        np.testing.assert_allclose(prof, np.asarray(hist.loc[seq, "cd"], dtype=np.float32), rtol=1e-6, atol=1e-6)
        assert page.evaluate("() => window.papercd.heat.last") == seq
        assert page.inner_text("#mode") == hist.loc[seq, "mode"].upper()
        page.close()
    finally:
        m.call(rep.stop())
    _no_outside_request(m)
