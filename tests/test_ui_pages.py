"""The screen's pages with NiceGUI's browser-less user simulation (the ``user`` fixture's own
``user_simulation``, on the screen's root): patients, the prescription form's errors beside their
field, the check's table and verdict, the login, a session started with a confirmation."""

from __future__ import annotations

import asyncio
import tomllib
from contextlib import asynccontextmanager
from typing import Any

import pytest

pytest.importorskip("nicegui")

from nicegui import app, ui
from nicegui.storage import Storage
from nicegui.testing import user_simulation

from test_ui_common import SHORT_TEXT, store_with_patient
from tractionlab.clinic.records import Store
from tractionlab.ui import pages
from tractionlab.ui.screen import Screen, UiSettings
from tractionlab.ui.security import PasswordFile

SECRET = "a password of the clinic"


@pytest.fixture
def anyio_backend():
    return "asyncio"


class _Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


@asynccontextmanager
async def _screen(
    tmp_path, *, text: str | None = SHORT_TEXT, password: str | None = None, clock: Any = None, speed: float = 1.0
):
    """A screen on a fresh store with patient P-001 (and a prescription), and a simulated user."""
    db = str(tmp_path / "records.sqlite")
    store_with_patient(db, text=text)
    if password:
        PasswordFile(tmp_path / "pw").set(password)
    Storage.path = tmp_path / "nicegui"  # NiceGUI's files in the test's folder
    app.storage = Storage()
    screen = Screen(UiSettings(db=db, password_file=tmp_path / "pw", session_timeout=60.0, speed=speed), Store.open(db))
    if clock is not None:
        screen.logins.clock = clock
    try:
        async with user_simulation(root=lambda: pages.root(screen)) as user:
            yield user, screen
    finally:
        screen.close()


def _browser(screen: Screen) -> str:
    (browser,) = screen.browsers
    return browser


def _set(user, marker: str, value: Any) -> None:
    """Enter ``value`` into the input marked ``marker`` (its change handlers run)."""
    with user.client:
        for el in user.find(marker=marker).elements:
            el.value = value


def _has(user, marker: str) -> bool:
    try:
        user.find(marker=marker)
    except AssertionError:
        return False
    return True


def _element(user, marker: str) -> Any:
    (el,) = user.find(marker=marker).elements
    return el


async def _eventually(check, timeout: float = 30.0) -> None:
    deadline = asyncio.get_running_loop().time() + timeout
    while not check():
        assert asyncio.get_running_loop().time() < deadline, "not within the time allowed"
        await asyncio.sleep(0.1)


@pytest.mark.anyio
async def test_patients_are_added_searched_and_edited(tmp_path):
    async with _screen(tmp_path) as (user, screen):
        await user.open("/patients")
        await _eventually(lambda: _has(user, "patients"))  # the list is read off the event loop
        assert [r["id"] for r in _element(user, "patients").rows] == ["P-001"]
        _set(user, "new-id", "John Smith")  # a name, not a pseudonym
        user.find(marker="add-patient").click()
        await _eventually(lambda: _element(user, "new-id").error is not None)
        assert "pseudonymous id" in _element(user, "new-id").error
        _set(user, "new-id", "P-002")
        _set(user, "new-mass", 70.0)
        user.find(marker="add-patient").click()
        await user.should_see("chosen: P-002")
        assert [p.id for p in screen.store.patients()] == ["P-001", "P-002"]
        _set(user, "search", "002")
        await _eventually(lambda: [r["id"] for r in _element(user, "patients").rows] == ["P-002"])
        _set(user, "search", "")
        user.find("Edit details").click()
        await user.should_see(marker="edit-mass")
        _set(user, "edit-mass", 500.0)
        user.find(marker="save-patient").click()
        await _eventually(lambda: _element(user, "edit-mass").error is not None)
        assert "[20, 300] kg" in _element(user, "edit-mass").error
        _set(user, "edit-mass", 72.0)
        _set(user, "edit-notes", "left hip replaced 2025")
        user.find(marker="save-patient").click()
        await _eventually(lambda: screen.store.patient("P-002").body_mass == 72.0)
        assert screen.store.patient("P-002").notes == "left hip replaced 2025"


@pytest.mark.anyio
async def test_a_bad_field_shows_the_parsers_error_beside_it_until_fixed(tmp_path):
    async with _screen(tmp_path, text=None) as (user, screen):
        await user.open("/patients")
        screen.browser(_browser(screen)).patient = "P-001"
        await user.open("/prescription")
        await user.should_see("no prescription stored yet: a new one")
        field = "field-limits.side_bending_deg"
        assert _element(user, field).value == 12.0 and _element(user, field).error is None
        _set(user, field, 20.0)
        assert "the device's outer bound" in _element(user, field).error
        await user.should_see("limits.side_bending_deg: expected a limit in (0, 15] deg (the device's outer bound)")
        user.find(marker="save-prescription").click()
        await user.should_see("fix the field marked in red first")
        assert screen.store.prescriptions("P-001") == ()
        _set(user, field, 11.0)
        assert _element(user, field).error is None
        user.find(marker="save-prescription").click()
        await _eventually(lambda: len(screen.store.prescriptions("P-001")) == 1)
        (saved,) = screen.store.prescriptions("P-001")
        assert tomllib.loads(saved.toml)["limits"]["side_bending_deg"] == 11.0
        await user.should_see("saved as version 1")


@pytest.mark.anyio
async def test_the_check_shows_each_item_with_its_margin_and_the_verdict(tmp_path):
    async with _screen(tmp_path) as (user, screen):
        await user.open("/patients")
        screen.browser(_browser(screen)).patient = "P-001"
        await user.open("/check")
        await _eventually(lambda: _has(user, "verdict"), timeout=60)
        await user.should_see("verdict: feasible: the plan may run")
        (table,) = user.find(kind=ui.table).elements
        rows = {r["name"]: r for r in table.rows}
        assert rows["range of motion"]["margin"] == "9 (75 %)"  # 12 deg allowed, 3 deg planned
        assert all(r["ok"] == "✔" for r in rows.values())


@pytest.mark.anyio
async def test_a_login_is_needed_a_wrong_password_refused_and_it_expires(tmp_path):
    clock = _Clock()
    async with _screen(tmp_path, password=SECRET, clock=clock) as (user, screen):
        await user.open("/patients")
        await user.should_see("This screen is protected: enter its password.")
        await user.should_not_see(marker="patients")
        _set(user, "password", "a wrong guess")
        user.find(marker="login").click()
        await user.should_see("wrong password", retries=30)
        await user.should_not_see(marker="patients")
        _set(user, "password", SECRET)
        user.find(marker="login").click()
        await user.should_see(marker="patients", retries=30)  # the page, after the login
        clock.now += 61.0  # a minute without an action: the login has expired
        _set(user, "new-id", "P-003")
        user.find(marker="add-patient").click()
        await user.should_see("This screen is protected: enter its password.", retries=30)
        assert [p.id for p in screen.store.patients()] == ["P-001"]  # the action was refused


@pytest.mark.anyio
async def test_a_session_starts_only_after_its_confirmation_and_runs_to_its_end(tmp_path):
    async with _screen(tmp_path, speed=4.0) as (user, screen):  # 1 s of wall time for the session's 4 s
        await user.open("/patients")
        screen.browser(_browser(screen)).patient = "P-001"
        await user.open("/session")
        await user.should_see(marker="start", retries=30)
        user.find(marker="start").click()
        await user.should_see("Start the session of patient P-001 on the simulated plant (4 times faster than real "
                              "time)? The device will move.")  # fmt: skip
        user.find("Cancel").click()
        await asyncio.sleep(0.3)
        assert screen.live is None
        user.find(marker="start").click()
        await user.should_see(marker="confirm")
        user.find(marker="confirm").click()
        await _eventually(lambda: screen.live is not None)
        await _eventually(lambda: not screen.live.running, timeout=60)
        await user.should_see("ended: completed", retries=20)
        assert screen.store.sessions("P-001")[0].outcome.value == "completed"
        assert len(_element(user, "progress").rows) == 2
