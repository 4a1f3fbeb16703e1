"""End to end, in a real headless Chromium (Playwright for Python driving Debian's ``chromium``)
against ``tractionlab ui`` in a process of its own: add a patient, write a prescription with a bad
field (its error beside it), fix it, check it, run a short simulated session to its end, pause and
stop one, see them in the history; a closed page does not stop a session; the login; and a screen
killed during a session on the (simulated) drives ends in a controlled stop by the session's
process itself.
"""

from __future__ import annotations

import os
import signal
import time
import uuid
from pathlib import Path

import pytest

from test_ui_common import SHORT_TEXT, start_screen, stop_screen, store_with_patient
from tractionlab.clinic.records import SessionOutcome, Store
from tractionlab.ui.security import PasswordFile

pytest.importorskip("nicegui")
playwright_api = pytest.importorskip("playwright.sync_api")

CHROMIUM = Path("/usr/bin/chromium")
pytestmark = pytest.mark.skipif(not CHROMIUM.is_file(), reason="Debian's chromium (apt-get install chromium)")

#: The short prescription's values the test types into the form (the rest are the form's defaults). The
#: tracking-error and acceleration limits are wide so that a pause holds: the supervisor's hold stops a moving
#: leg within a period or two (about 140 deg/s^2 here) and then lets the plan run on from the held leg.
TYPED = {"motion.amplitude_deg": 3, "motion.period_s": 2.5, "motion.fade_in_s": 1, "traction.set_force": 60,
         "traction.max": 300, "traction.ramp_up": 0.6, "traction.hold": 0.8, "traction.ramp_down": 0.6,
         "session.trials": 2, "session.trial_duration_s": 2, "session.dt_s": 0.01,
         "limits.tracking_error_deg": 10, "limits.acceleration_deg_s2": 180}  # fmt: skip


@pytest.fixture(scope="module")
def browser():
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        yield b
        b.close()


@pytest.fixture(scope="module")
def screen(tmp_path_factory, browser):
    """One screen on the simulated plant for the module's tests (its store has no patient yet)."""
    tmp = tmp_path_factory.mktemp("screen")
    db = tmp / "records.sqlite"
    proc, url = start_screen(tmp, "--db", str(db), "--password-file", str(tmp / "pw"))
    yield url, str(db)
    stop_screen(proc)


def _page(browser, url: str, path: str = "/patients"):
    page = browser.new_page(viewport={"width": 1400, "height": 900})
    page.set_default_timeout(30_000)
    page.goto(url + path)
    return page


def _field(page, name: str):
    return page.get_by_test_id(f"field-{name}")


def _fill(page, name: str, value) -> None:
    el = _field(page, name)
    el.fill(str(value))
    el.press("Tab")


def _choose(page, name: str, option: str) -> None:
    _field(page, name).click()
    page.get_by_role("option", name=option, exact=True).click()


def _go(page, name: str) -> None:
    page.locator("header").get_by_role("button", name=name).click()


def _start(page, plant: str | None = None) -> None:
    _go(page, "Session")
    if plant:
        page.get_by_test_id("plant").get_by_text(plant).click()
    page.get_by_test_id("start").click()
    where = plant or "the simulated plant (in real time)"  # the screen's --speed is 1
    playwright_api.expect(page.get_by_text(f"Start the session of patient P-001 on {where}?")).to_be_visible()
    page.get_by_test_id("confirm").click()


def _ended(page, timeout: float = 60.0) -> str:
    status = page.get_by_test_id("status")
    deadline = time.monotonic() + timeout
    while "ended:" not in status.inner_text():
        assert time.monotonic() < deadline, status.inner_text()
        page.wait_for_timeout(200)
    return status.inner_text()


def _wait_until_ended(db: str, timeout: float = 60.0) -> None:
    """Wait, with no page open, until the store says the newest session has ended."""
    deadline = time.monotonic() + timeout
    while True:
        with Store.open(db) as store:
            if store.sessions("P-001")[-1].outcome is not SessionOutcome.RUNNING:
                return
        assert time.monotonic() < deadline, "the session did not end in time"
        time.sleep(0.1)


def _running(page) -> None:
    """Wait until the session's loop runs (the trial counter shows)."""
    playwright_api.expect(page.get_by_test_id("trial")).to_contain_text("trial 1 of 2", timeout=60_000)


def test_a_patient_a_prescription_with_a_bad_field_the_check_a_session_that_outlives_its_page_and_its_history(
    browser, screen
):
    url, db = screen
    page = _page(browser, url)
    page.get_by_test_id("new-id").fill("P-001")
    page.get_by_test_id("new-mass").fill("78")
    page.get_by_test_id("new-height").fill("1.76")
    page.get_by_test_id("add-patient").click()
    playwright_api.expect(page.get_by_test_id("chosen")).to_have_text("chosen: P-001")
    _go(page, "Prescription")
    _choose(page, "patient.sex", "male")
    _choose(page, "traction.mode", "constant")
    _choose(page, "traction.force_unit", "N")
    for name, value in TYPED.items():
        _fill(page, name, value)
    playwright_api.expect(page.get_by_test_id("form-error")).to_have_text("")
    _fill(page, "limits.side_bending_deg", 20)  # beyond the device's 15 deg
    beside = _field(page, "limits.side_bending_deg").locator("xpath=ancestor::label")
    playwright_api.expect(beside).to_contain_text("expected a limit in (0, 15] deg (the device's outer bound)")
    _fill(page, "limits.side_bending_deg", 12)
    playwright_api.expect(beside).not_to_contain_text("expected")
    page.get_by_test_id("save-prescription").click()
    playwright_api.expect(page.locator(".q-notification").last).to_contain_text("saved as version 1")
    _go(page, "Check")
    playwright_api.expect(page.get_by_test_id("verdict")).to_have_text("verdict: feasible: the plan may run",
                                                                      timeout=60_000)  # fmt: skip
    _start(page)
    _running(page)
    # closing the page does not stop the session: the therapist closes the tab in the middle of the first
    # trial, and no page of the screen is open until the session has ended (its heartbeat is the screen's)
    page.close()
    _wait_until_ended(db)
    again = _page(browser, url, "/session")
    assert _ended(again) == "ended: completed"
    _go(again, "Patients")
    again.get_by_role("cell", name="P-001", exact=True).click()  # a new page: a browser with no patient chosen
    _go(again, "History")
    playwright_api.expect(again.get_by_test_id("sessions")).to_contain_text("completed")
    with Store.open(db) as store:
        (session,) = store.sessions("P-001")
    assert session.outcome is SessionOutcome.COMPLETED and [t.outcome.value for t in session.trials] == ["learned"] * 2
    again.close()


def test_a_session_paused_then_stopped_through_the_supervisor(browser, screen):
    url, db = screen
    page = _page(browser, url)
    page.get_by_role("cell", name="P-001", exact=True).click()
    _start(page)
    _running(page)
    page.get_by_test_id("pause").click()
    playwright_api.expect(page.get_by_test_id("mode")).to_have_text("PAUSE")
    page.get_by_test_id("stop").click()
    assert _ended(page) == "ended: stopped"
    events = page.get_by_test_id("events")
    playwright_api.expect(events).to_contain_text("emergency_stop")
    playwright_api.expect(events).to_contain_text("pause")
    _go(page, "History")
    playwright_api.expect(page.get_by_test_id("history-events")).to_contain_text("emergency_stop")
    with Store.open(db) as store:
        last = store.sessions("P-001")[-1]
    assert last.outcome is SessionOutcome.STOPPED
    assert [e.kind for e in last.trials[-1].events] == ["pause", "emergency_stop"]
    page.close()


def test_the_login_refuses_a_wrong_password_and_expires(browser, tmp_path):
    PasswordFile(tmp_path / "pw").set("the clinic's password")
    proc, url = start_screen(tmp_path, "--db", str(tmp_path / "r.sqlite"), "--password-file", str(tmp_path / "pw"),
                             "--session-minutes", "0.05")  # fmt: skip
    try:
        page = _page(browser, url)
        playwright_api.expect(page.get_by_text("This screen is protected")).to_be_visible()
        page.get_by_test_id("password").fill("a wrong guess")
        page.get_by_test_id("login").click()
        playwright_api.expect(page.get_by_test_id("login-message")).to_have_text("wrong password")
        assert page.get_by_test_id("patients").count() == 0
        page.get_by_test_id("password").fill("the clinic's password")
        page.get_by_test_id("login").click()
        playwright_api.expect(page.get_by_test_id("patients")).to_be_visible()
        # 3 s without an action: the login expires and the page shows the login again
        playwright_api.expect(page.get_by_text("This screen is protected")).to_be_visible(timeout=15_000)
        assert page.get_by_test_id("patients").count() == 0
    finally:
        stop_screen(proc)


def _children(pid: int) -> list[int]:
    found: list[int] = []
    for task in Path(f"/proc/{pid}/task").iterdir():
        found += [int(c) for c in (task / "children").read_text().split()]
    return found


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"


def test_a_killed_screen_ends_the_drives_session_in_a_controlled_stop(browser, tmp_path):
    pytest.importorskip("canopen")
    db = str(tmp_path / "r.sqlite")
    store_with_patient(db, text=SHORT_TEXT)
    bus = f"virtual:ui-{uuid.uuid4().hex[:8]}"
    proc, url = start_screen(tmp_path, "--db", db, "--password-file", str(tmp_path / "pw"), "--bus", bus,
                             "--lock-step", "--heartbeat-timeout", "1")  # fmt: skip
    try:
        page = _page(browser, url)
        page.get_by_role("cell", name="P-001", exact=True).click()
        _start(page, plant=f"the drives on {bus}")
        _running(page)
        loops = _children(proc.pid)
        assert loops, "the session runs in a process of its own"
        os.kill(proc.pid, signal.SIGKILL)  # the screen is gone, at once
        proc.wait(10)
        deadline = time.monotonic() + 60
        while any(_alive(pid) for pid in loops):
            assert time.monotonic() < deadline, "the session's process did not end by itself"
            time.sleep(0.2)
        with Store.open(db) as store:
            (session,) = store.sessions("P-001")
        assert session.device == f"drives on {bus} (the simulated device)"
        assert session.outcome is SessionOutcome.STOPPED
        last = session.trials[-1]
        assert last.outcome.value == "stopped" and [e.kind for e in last.events] == ["emergency_stop"]
        page.close()
    finally:
        stop_screen(proc)
