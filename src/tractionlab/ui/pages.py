"""The screen's pages: Patients, Prescription, Check, Session, History (NiceGUI sub-pages).

Each page is built when a browser opens it, from the record store; nothing here runs a
session's loop (:mod:`tractionlab.ui.live`). Work that takes time (the check, the store's
queries, the figures) runs in a worker thread (``run.io_bound``), never in the event loop. What
moves the device (start, resume) asks for a confirmation first; a stop never does. An action
that moves the device or writes a record needs a valid login (when a password is set); a stop
needs none.
"""

from __future__ import annotations

import base64
import io
import math
import tempfile
import tomllib
import zipfile
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from tractionlab.clinic.prescription import parse_prescription
from tractionlab.clinic.records import EXPORT_FORMATS, PatientInfo, Sex
from tractionlab.clinic.session import check_prescription
from tractionlab.control.safety import Mode, Request
from tractionlab.core.units import to_deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import leg_axial_load
from tractionlab.ui import forms
from tractionlab.ui.live import LiveSpec, MessageKind, Plant

if TYPE_CHECKING:
    from tractionlab.ui.screen import Screen

__all__ = ["check_page", "history_page", "patients_page", "prescription_page", "root", "session_page"]

#: The pages in the header, in order.
NAV = (("Patients", "/patients"), ("Prescription", "/prescription"), ("Check", "/check"), ("Session", "/session"),
       ("History", "/history"))  # fmt: skip
#: The live plots' refresh period, s (20 Hz).
LIVE_PERIOD = 0.05
_MODE_COLOR = {Mode.RUN: "positive", Mode.PAUSE: "warning", Mode.STOPPING: "negative", Mode.STOPPED: "grey"}


def _ui() -> Any:
    from nicegui import ui

    return ui


async def _io(fn: Callable[[], Any]) -> Any:
    """``fn()`` in a worker thread (the event loop goes on)."""
    from nicegui import run

    return await run.io_bound(fn)


def _tag(element: Any, name: str) -> Any:
    """Mark an element for the tests (NiceGUI's marker and a ``data-testid`` for the browser)."""
    element.mark(name)
    element.props(f"data-testid={name}")
    return element


def _allowed(screen: Screen, browser: str) -> bool:
    """Whether ``browser`` may act (its login valid, and extended); else back to the login."""
    if screen.logins.touch(browser):
        return True
    ui = _ui()
    ui.notify("the login has expired: log in again", type="warning")
    ui.navigate.reload()
    return False


async def _confirm(text: str, action: str) -> bool:
    """Ask before an action that moves the device."""
    ui = _ui()
    with ui.dialog() as dialog, ui.card():
        ui.label(text).classes("text-lg")
        with ui.row():
            ui.button("Cancel", on_click=lambda: dialog.submit(False)).props("flat")
            _tag(ui.button(action, on_click=lambda: dialog.submit(True), color="primary"), "confirm")
    result = await dialog
    dialog.delete()
    return bool(result)


# ---------------------------------------------------------------------------------------- the frame
def root(screen: Screen) -> None:
    """Every page: the login when one is needed, else the header and the sub-pages."""
    from nicegui import app

    ui = _ui()
    screen.ensure_beating()
    browser = str(app.storage.browser["id"])
    ui.page_title("tractionlab")
    if screen.logins.required and not screen.logins.valid(browser):
        _login(screen, browser)
        return
    _header(screen, browser)
    pages = {"/": patients_page, "/patients": patients_page, "/prescription": prescription_page, "/check": check_page,
             "/session": session_page, "/history": history_page}  # fmt: skip
    with ui.column().classes("w-full p-2"):
        ui.sub_pages(pages, data={"screen": screen, "browser": browser})
    if screen.logins.required:

        def expire() -> None:
            if not screen.logins.valid(browser):
                ui.navigate.reload()  # the page is rebuilt as the login

        ui.timer(1.0, expire)


def _login(screen: Screen, browser: str) -> None:
    ui = _ui()
    with ui.card().classes("absolute-center w-96"):
        ui.label("tractionlab").classes("text-h5")
        ui.label("This screen is protected: enter its password.")
        password = _tag(ui.input("Password", password=True), "password").classes("w-full")
        message = _tag(ui.label(""), "login-message").classes("text-negative")

        async def attempt() -> None:
            if await _io(lambda: screen.logins.login(browser, password.value or "")):
                ui.navigate.reload()
                return
            import asyncio

            await asyncio.sleep(1.0)  # every wrong guess costs a second
            message.set_text("wrong password")
            password.set_value("")

        password.on("keydown.enter", attempt)
        _tag(ui.button("Log in", on_click=attempt), "login")


def _header(screen: Screen, browser: str) -> None:
    ui = _ui()
    with ui.header().classes("items-center gap-1 bg-slate-800"):
        ui.label("tractionlab").classes("text-h6 mr-4")
        for name, path in NAV:
            ui.button(name, on_click=lambda p=path: ui.navigate.to(p)).props("flat color=white no-caps")
        ui.space()
        patient = _tag(ui.label(""), "current-patient").classes("text-sm mr-4")
        status = _tag(ui.label(""), "live-status").classes("text-sm mr-4")

        def emergency() -> None:
            at = screen.request(Request.STOP)
            if at is None:
                ui.notify("no session is running")
            else:
                ui.notify(f"EMERGENCY STOP requested: the supervisor stops at the next sample (after t = {at:.3f} s)",
                          type="negative")  # fmt: skip

        _tag(ui.button("EMERGENCY STOP", on_click=emergency, color="red"), "estop").props("size=lg icon=front_hand")
        if screen.logins.required:

            def logout() -> None:
                screen.logins.logout(browser)
                ui.navigate.reload()

            ui.button("Log out", on_click=logout).props("flat color=white no-caps")

    def refresh() -> None:
        state = screen.browser(browser)
        patient.set_text(f"patient {state.patient}" if state.patient else "no patient chosen")
        live = screen.live
        status.set_text("" if live is None else (_live_line(live) if live.running else "last session ended"))

    refresh()
    ui.timer(0.5, refresh)


def _live_line(live: Any) -> str:
    if not live.rows.shape[0]:
        return f"session of {live.spec.patient}: starting"
    trial = int(live.column("trial")[-1]) + 1
    mode = tuple(Mode)[int(live.column("mode")[-1])]
    return f"session of {live.spec.patient}: trial {trial}, {mode}"


def _need_patient(screen: Screen, browser: str) -> str | None:
    """The browser's patient, or a note and a way to the Patients page."""
    ui = _ui()
    pid = screen.browser(browser).patient
    if pid is None:
        ui.label("Choose a patient first.").classes("text-lg")
        ui.button("Patients", on_click=lambda: ui.navigate.to("/patients"))
    return pid


# ---------------------------------------------------------------------------------------- patients
_PATIENT_COLUMNS = [
    {"name": "id", "label": "id", "field": "id", "sortable": True, "align": "left"},
    {"name": "sex", "label": "sex", "field": "sex", "align": "left"},
    {"name": "body_mass", "label": "body mass [kg]", "field": "body_mass"},
    {"name": "height", "label": "height [m]", "field": "height"},
    {"name": "added", "label": "added", "field": "added"},
    {"name": "notes", "label": "notes", "field": "notes", "align": "left"},
]


def _patient_row(p: PatientInfo) -> dict[str, Any]:
    return {"id": p.id, "sex": p.sex.value, "body_mass": "-" if p.body_mass is None else f"{p.body_mass:g}",
            "height": "-" if p.height is None else f"{p.height:g}",
            "added": f"{p.created_at:%Y-%m-%d}" if p.created_at else "-", "notes": p.notes}  # fmt: skip


def _matches(row: dict[str, Any], text: str | None) -> bool:
    text = (text or "").strip().lower()
    return not text or text in row["id"].lower() or text in row["notes"].lower()


def _patient_inputs(prefix: str, patient: PatientInfo | None = None) -> dict[str, Any]:
    """The inputs of a patient's details (id only for a new one), by the field names of PatientInfo's errors."""
    ui = _ui()
    inputs: dict[str, Any] = {}
    if patient is None:
        inputs["patient.id"] = _tag(ui.input("Patient id (a pseudonym, never a name)"), f"{prefix}-id")
    sex = patient.sex.value if patient else Sex.UNKNOWN.value
    inputs["patient.sex"] = _tag(ui.select([s.value for s in Sex], value=sex, label="Sex"), f"{prefix}-sex")
    inputs["patient.body_mass"] = _tag(ui.number("Body mass [kg]", value=patient.body_mass if patient else None),
                                       f"{prefix}-mass")  # fmt: skip
    inputs["patient.height"] = _tag(ui.number("Height [m]", value=patient.height if patient else None),
                                    f"{prefix}-height")  # fmt: skip
    notes = ui.textarea("Notes (no identifying details)", value=patient.notes if patient else "")
    inputs["patient.notes"] = _tag(notes, f"{prefix}-notes")
    for el in inputs.values():
        el.classes("w-full").without_auto_validation()
    return inputs


def _patient_of(inputs: dict[str, Any], pid: str) -> PatientInfo:
    """The PatientInfo of the inputs; its ValidationError is shown beside the field it names."""
    for el in inputs.values():
        el.error = None
    try:
        value = {name.removeprefix("patient."): el.value for name, el in inputs.items() if name != "patient.id"}
        return PatientInfo(id=pid, **{**value, "notes": value["notes"] or ""})
    except ValidationError as err:
        target = inputs.get(err.field) or inputs.get("patient.id") or next(iter(inputs.values()))
        target.error = f"expected {err.expected}"
        raise


async def patients_page(screen: Screen, browser: str) -> None:
    """Patients: the list (search), add one, edit one, choose one."""
    ui = _ui()
    state = screen.browser(browser)
    ui.label("Patients").classes("text-h5")
    all_rows: list[dict[str, Any]] = [_patient_row(p) for p in await _io(screen.store.patients)]
    with ui.row().classes("w-full items-start no-wrap gap-6"):
        with ui.column().classes("grow"):
            search = _tag(ui.input("Search (id or notes)"), "search").props("clearable").classes("w-80")
            table = ui.table(columns=_PATIENT_COLUMNS, rows=all_rows, row_key="id", selection="single",
                             pagination=15).classes("w-full")  # fmt: skip
            _tag(table, "patients")
            chosen = _tag(ui.label(""), "chosen").classes("text-lg")
            with ui.row():
                edit = ui.button("Edit details", icon="edit")
                ui.button("Prescription", icon="description", on_click=lambda: ui.navigate.to("/prescription"))
                ui.button("History", icon="timeline", on_click=lambda: ui.navigate.to("/history"))

        def show_rows(rows: list[dict[str, Any]]) -> None:
            table.rows = [r for r in rows if _matches(r, search.value)]
            table.selected = [r for r in table.rows if r["id"] == state.patient]
            table.update()
            chosen.set_text(f"chosen: {state.patient}" if state.patient else "choose a patient in the list")

        def choose(pid: str | None) -> None:
            if pid is not None:
                state.patient = pid
            show_rows(all_rows)

        search.on_value_change(lambda: show_rows(all_rows))
        table.on_select(lambda e: choose(e.selection[0]["id"] if e.selection else None))
        table.on("rowClick", lambda e: choose(e.args[1]["id"]) if len(e.args) > 1 else None)
        with ui.card().classes("w-96"):
            ui.label("Add a patient").classes("text-h6")
            inputs = _patient_inputs("new")

            async def add() -> None:
                if not _allowed(screen, browser):
                    return
                try:
                    patient = _patient_of(inputs, (inputs["patient.id"].value or "").strip())
                    added = await _io(lambda: screen.store.add_patient(patient))
                except ValidationError as err:
                    inputs["patient.id"].error = inputs["patient.id"].error or f"expected {err.expected}"
                    return
                all_rows.append(_patient_row(added))
                all_rows.sort(key=lambda r: r["id"])
                ui.notify(f"added patient {added.id}", type="positive")
                inputs["patient.id"].set_value("")
                choose(added.id)

            _tag(ui.button("Add patient", icon="person_add", on_click=add), "add-patient")
    edit.on_click(lambda: _edit_patient(screen, browser, all_rows, show_rows))
    show_rows(all_rows)


async def _edit_patient(screen: Screen, browser: str, rows: list[dict[str, Any]], show: Callable) -> None:
    """The dialog that changes the chosen patient's details."""
    ui = _ui()
    pid = screen.browser(browser).patient
    if pid is None:
        ui.notify("choose a patient in the list first")
        return
    patient = await _io(lambda: screen.store.patient(pid))
    with ui.dialog() as dialog, ui.card().classes("w-96"):
        ui.label(f"Patient {pid}").classes("text-h6")
        inputs = _patient_inputs("edit", patient)

        async def save() -> None:
            if not _allowed(screen, browser):
                return
            try:
                changed = _patient_of(inputs, pid)
                stored = await _io(lambda: screen.store.update_patient(changed))
            except ValidationError:
                return
            rows[:] = [_patient_row(stored) if r["id"] == pid else r for r in rows]
            show(rows)
            ui.notify(f"patient {pid} changed", type="positive")
            dialog.close()

        with ui.row():
            ui.button("Cancel", on_click=dialog.close).props("flat")
            _tag(ui.button("Save", on_click=save), "save-patient")
    dialog.open()


# ---------------------------------------------------------------------------------------- prescription
def _field_input(field: forms.FormField, values: dict[str, Any], changed: Callable[[str, Any], None]) -> Any:
    """The input of one form field (its unit in the label, its limits as the hint)."""
    ui = _ui()
    unit = forms.unit_of(field, values)
    label = f"{field.label} [{unit}]" if unit else field.label
    value = values.get(field.name)

    def on_change(e: Any) -> None:
        changed(field.name, e.value)

    if field.kind in (forms.FieldKind.NUMBER, forms.FieldKind.INTEGER):
        el = ui.number(label, value=value, on_change=on_change)
    elif field.kind is forms.FieldKind.CHOICE:
        el = ui.select(list(field.choices), value=value, label=label, on_change=on_change, clearable=not field.required)
    else:
        el = ui.input(label, value="" if value is None else str(value), on_change=on_change)
    el.props["hint"] = field.limit + ("" if field.required else " (optional)")
    el.props["dense"] = True
    el.without_auto_validation()  # the parser's error stays beside the field (NiceGUI would clear it on a change)
    return _tag(el, f"field-{field.name}").classes("w-64")


def _preview_options(p: Any) -> tuple[dict[str, Any], dict[str, Any]]:
    """The preview plots of one trial: the planned side bending and the traction profile."""
    ref, force = p.reference(), p.traction_profile()
    step = max(1, ref.t.size // 400)
    t = ref.t[::step]
    lim = to_deg(p.limits.side_bending)

    def chart(title: str, name: str, y: np.ndarray, limits: list[float], unit: str) -> dict[str, Any]:
        lines = [{"yAxis": round(x, 4)} for x in limits]
        return {
            "animation": False, "title": {"text": title, "textStyle": {"fontSize": 13}},
            "grid": {"left": 50, "right": 20, "top": 35, "bottom": 30},
            "xAxis": {"type": "value", "name": "s", "max": float(t[-1])}, "yAxis": {"type": "value", "name": unit},
            "series": [{"type": "line", "name": name, "showSymbol": False, "data": _pairs(t, y[::step]),
                        "markLine": {"symbol": "none", "data": lines, "lineStyle": {"type": "dotted"}}}],
        }  # fmt: skip

    return (
        chart("Plan: side bending, one trial (dotted: limits)", "gamma_d", to_deg(ref.gamma), [lim, -lim], "deg"),
        chart("Plan: traction on the spine (dotted: the maximum)", "F", force, [p.traction.maximum], "N"),
    )  # fmt: skip


def _pairs(t: np.ndarray, y: np.ndarray) -> list[list[float | None]]:
    """``[[t, y], ...]`` rounded for the browser (None where y is not a number)."""
    return [[round(float(a), 3), round(float(b), 4) if math.isfinite(b) else None] for a, b in zip(t, y, strict=True)]


def _draft(screen: Screen, browser: str, pid: str, stored: tuple, patient: PatientInfo) -> tuple[dict, list[str]]:
    """The form's values: the browser's draft, else the newest stored version, else a new prescription."""
    state = screen.browser(browser)
    if state.draft is not None and state.draft_patient == pid:
        return state.draft, []
    left: list[str] = []
    if stored:
        values, left = forms.from_document(tomllib.loads(stored[0].toml))
    else:
        values = forms.default_values(patient)
    state.draft, state.draft_patient = values, pid
    return values, left


def _show_result(result: forms.FormResult, values: dict, inputs: dict, labels: tuple, charts: tuple) -> Any:
    """Show a validation of the form: the error beside its input (and on top), else the preview."""
    banner, stale, text = labels
    for f in forms.FIELDS:
        el = inputs[f.name]
        el.set_visibility(forms.visible(f, values))
        el.error = None
        if f.force:
            el.props["label"] = f"{f.label} [{forms.unit_of(f, values)}]"
    if result.error is not None:
        message = f"expected {result.error.expected}, got {result.error.value!r}"
        if result.field in inputs:
            inputs[result.field].error = message
        banner.set_text(f"{result.error.field}: {message}")
        stale.set_text("the plots show the last valid values")
    else:
        banner.set_text("")
        stale.set_text("")
        for chart, options in zip(charts, _preview_options(result.prescription), strict=True):
            chart.options.clear()
            chart.options.update(options)
            chart.update()
    text.set_content(forms.to_text(result.document))
    return result


async def prescription_page(screen: Screen, browser: str) -> None:
    """Prescription: every field with its unit and limits, checked by the parser as it is typed."""
    ui = _ui()
    pid = _need_patient(screen, browser)
    if pid is None:
        return
    patient = await _io(lambda: screen.store.patient(pid))
    stored = await _io(lambda: screen.store.prescriptions(pid))
    values, left = _draft(screen, browser, pid, stored, patient)
    ui.label(f"Prescription of {pid}").classes("text-h5")
    ui.label(f"stored: version {stored[0].version} of {stored[0].created_at:%Y-%m-%d %H:%M} UTC (newest)" if stored
             else "no prescription stored yet: a new one").classes("text-sm")  # fmt: skip
    if left:
        ui.label("not shown in the form (kept out of a new version): " + ", ".join(left)).classes("text-warning")
    banner = _tag(ui.label(""), "form-error").classes("text-negative text-lg")
    inputs: dict[str, Any] = {}
    with ui.row().classes("w-full no-wrap items-start gap-4"):
        with ui.column().classes("grow"):
            for table in dict.fromkeys(f.table for f in forms.FIELDS):
                with ui.card().classes("w-full"):
                    ui.label(f"[{table}]").classes("text-subtitle1 font-mono")
                    with ui.row().classes("gap-3"):
                        for f in (f for f in forms.FIELDS if f.table == table):
                            inputs[f.name] = _field_input(f, values, lambda n, x: changed(n, x))
        with ui.column().classes("w-[30rem] shrink-0 sticky top-20"):
            stale = ui.label("").classes("text-warning text-sm")
            charts = (ui.echart({}).classes("w-full h-56"), ui.echart({}).classes("w-full h-56"))
            with ui.row():
                save = _tag(ui.button("Save as a new version", icon="save"), "save-prescription")
                ui.button("Check", icon="fact_check", on_click=lambda: ui.navigate.to("/check"))
            with ui.expansion("The prescription file (TOML)").classes("w-full"):
                text = ui.code("", language="toml").classes("w-full text-xs")

    def revalidate() -> forms.FormResult:
        return _show_result(forms.validate(values, source=f"tractionlab ui: {pid}"), values, inputs,
                            (banner, stale, text), charts)  # fmt: skip

    def changed(name: str, value: Any) -> None:
        values[name] = value
        revalidate()

    async def store_it() -> None:
        if not _allowed(screen, browser):
            return
        result = revalidate()
        if not result.ok:
            ui.notify("fix the field marked in red first", type="negative")
            return
        body = forms.to_text(result.document, header=f"prescription of patient {pid}, written with tractionlab ui")
        info = await _io(lambda: screen.store.add_prescription(pid, body, source="tractionlab ui",
                                                               created_by="tractionlab ui"))  # fmt: skip
        new = not stored or info.version > stored[0].version
        ui.notify(f"saved as version {info.version}" if new else f"unchanged: it is version {info.version}",
                  type="positive")  # fmt: skip

    save.on_click(store_it)
    revalidate()


# ---------------------------------------------------------------------------------------- check
_CHECK_COLUMNS = [
    {"name": "ok", "label": "", "field": "ok"},
    {"name": "name", "label": "item", "field": "name", "align": "left"},
    {"name": "value", "label": "plan", "field": "value"},
    {"name": "limit", "label": "limit", "field": "limit"},
    {"name": "unit", "label": "unit", "field": "unit", "align": "left"},
    {"name": "margin", "label": "margin", "field": "margin"},
    {"name": "detail", "label": "detail", "field": "detail", "align": "left"},
]


def check_rows(report: Any) -> list[dict[str, Any]]:
    """The check's items as table rows, each with its margin (limit - plan, and in percent of the limit)."""
    rows = []
    for it in report.items:
        margin = it.limit - it.value
        share = f" ({100 * margin / it.limit:.0f} %)" if it.limit and math.isfinite(margin) else ""
        rows.append({"ok": "✔" if it.ok else "✘", "name": it.name, "value": f"{it.value:.4g}",
                     "limit": f"{it.limit:.4g}", "unit": it.unit, "margin": f"{margin:.3g}{share}",
                     "detail": it.detail})  # fmt: skip
    return rows


async def _newest(screen: Screen, pid: str) -> Any:
    """The patient's newest stored prescription, parsed (None: none, or a note shown)."""
    ui = _ui()
    stored = await _io(lambda: screen.store.prescriptions(pid))
    if not stored:
        ui.label("No prescription is stored for this patient yet.").classes("text-lg")
        ui.button("Prescription", on_click=lambda: ui.navigate.to("/prescription"))
        return None
    return stored[0]


async def check_page(screen: Screen, browser: str) -> None:
    """Check: the newest stored prescription's check, each item with its margin, and the verdict."""
    ui = _ui()
    pid = _need_patient(screen, browser)
    info = None if pid is None else await _newest(screen, pid)
    if info is None:
        return
    ui.label(f"Check of {pid}'s prescription, version {info.version}").classes("text-h5")
    report = screen.checks.get(info.sha256)
    if report is None:
        with ui.row().classes("items-center") as waiting:
            ui.spinner(size="lg")
            ui.label("checking the whole plan before anything moves (the dry run and the convergence analysis)")
        p = parse_prescription(tomllib.loads(info.toml), source=f"{pid} v{info.version}")
        report = await _io(lambda: check_prescription(p))
        screen.checks[info.sha256] = report
        waiting.delete()
    ui.table(columns=_CHECK_COLUMNS, rows=check_rows(report), row_key="name").classes("w-full")
    verdict = "feasible: the plan may run" if report.ok else "NOT feasible: fix the prescription"
    _tag(ui.label(f"verdict: {verdict}"), "verdict").classes(
        "text-h6 " + ("text-positive" if report.ok else "text-negative")
    )
    if report.ok:
        ui.button("Go to the session", icon="play_arrow", on_click=lambda: ui.navigate.to("/session"))


# ---------------------------------------------------------------------------------------- session
def _live_chart(title: str, unit: str, names: tuple[str, ...]) -> Any:
    ui = _ui()
    return ui.echart({
        "animation": False, "title": {"text": title, "textStyle": {"fontSize": 13}},
        "legend": {"top": 0, "right": 0}, "grid": {"left": 55, "right": 20, "top": 35, "bottom": 30},
        "xAxis": {"type": "value", "name": "s", "min": "dataMin", "max": "dataMax"},
        "yAxis": {"type": "value", "name": unit, "scale": True},
        "series": [{"type": "line", "name": n, "showSymbol": False, "data": []} for n in names],
    }).classes("h-52").style("width: 56rem")  # fmt: skip


class _SessionView:
    """The live part of the Session page, refreshed at 20 Hz from the live session."""

    def __init__(self, screen: Screen, browser: str) -> None:
        ui = _ui()
        self.screen, self.browser = screen, browser
        with ui.row().classes("items-center gap-4"):
            self.mode = _tag(ui.badge("no session", color="grey"), "mode").classes("text-lg p-2")
            self.trial = _tag(ui.label(""), "trial").classes("text-lg")
            self.status = _tag(ui.label(""), "status")
            self.again = ui.button("New session", icon="replay", on_click=lambda: ui.navigate.reload())
            self.again.set_visibility(False)
        with ui.row().classes("gap-3"):
            self.pause = _tag(ui.button("Pause", icon="pause", on_click=self.toggle_pause), "pause").props("size=xl")
            _tag(ui.button("Stop", icon="stop", color="orange", on_click=self.stop), "stop").props("size=xl")
            _tag(ui.button("EMERGENCY STOP", icon="front_hand", color="red", on_click=self.stop), "estop-big").props(
                "size=xl"
            )
        with ui.row().classes("w-full no-wrap gap-4"):
            with ui.column():
                self.charts = (
                    _live_chart("Side bending", "deg", ("desired", "measured")),
                    _live_chart("Traction on the spine", "N", ("prescribed", "measured")),
                    _live_chart("Cable tensions", "N", ("cable 1", "cable 2")),
                )
            with ui.column().classes("w-96"):
                ui.label("Learning: RMS tracking error per trial (measured)").classes("text-subtitle2")
                self.progress = _tag(ui.table(columns=[
                    {"name": "trial", "label": "trial", "field": "trial"},
                    {"name": "rms", "label": "RMS [deg]", "field": "rms"},
                    {"name": "max", "label": "max [deg]", "field": "max"},
                    {"name": "end", "label": "end", "field": "end"}],
                    rows=[], row_key="trial"), "progress")  # fmt: skip
                ui.label("The supervisor's events").classes("text-subtitle2")
                self.events = _tag(ui.table(columns=[
                    {"name": "time", "label": "t [s]", "field": "time"},
                    {"name": "kind", "label": "kind", "field": "kind", "align": "left"},
                    {"name": "message", "label": "message", "field": "message", "align": "left"}],
                    rows=[], row_key="seq"), "events")  # fmt: skip
        self._shown = -1

    def stop(self) -> None:
        at = self.screen.request(Request.STOP)
        ui = _ui()
        if at is None:
            ui.notify("no session is running")
        else:
            ui.notify(
                f"stop requested: the supervisor stops at the next sample (after t = {at:.3f} s)", type="negative"
            )

    async def toggle_pause(self) -> None:
        ui, live = _ui(), self.screen.live
        if live is None or not live.running:
            ui.notify("no session is running")
            return
        if self.pause.text == "Pause":
            at = live.post(Request.PAUSE)
            ui.notify(f"pause requested: force and leg held from the next sample (after t = {at:.3f} s)")
            return
        if not _allowed(self.screen, self.browser) or not await _confirm("Resume: the device moves again.", "Resume"):
            return
        live.post(Request.RESUME)

    def refresh(self) -> None:
        live = self.screen.live
        if live is None:
            return
        live.poll()
        self._indicators(live)
        if live.rows.shape[0] and live.rows.shape[0] != self._shown:
            self._plots(live)
        self._tables(live)

    def _indicators(self, live: Any) -> None:
        n = live.prescription.session.trials
        if live.rows.shape[0]:
            mode = tuple(Mode)[int(live.column("mode")[-1])]
            trial = int(live.column("trial")[-1]) + 1
            self.mode.set_text(str(mode).upper())
            self.mode.props(f"color={_MODE_COLOR[mode]}")
            self.trial.set_text(f"trial {trial} of {n}, t = {live.column('t')[-1]:.1f} s")
            self.pause.set_text("Resume" if mode == Mode.PAUSE else "Pause")
        statuses = [m.text for m in live.messages if m.kind is MessageKind.STATUS]
        self.again.set_visibility(live.outcome is not None)
        if live.outcome is not None:
            self.status.set_text(f"ended: {live.outcome.text}")
            self.mode.set_text("ENDED" if live.outcome.kind is MessageKind.FINISHED else "FAILED")
        elif statuses:
            self.status.set_text(statuses[-1])

    def _plots(self, live: Any) -> None:
        p, t = live.prescription, live.column("t")
        spine = live.column("load_cell") - leg_axial_load(
            p.robot, live.column("gamma"), p.alpha, live.column("gamma_dot")
        )
        series = (
            (to_deg(live.column("gamma_d")), to_deg(live.column("gamma"))),
            (live.column("traction_demand"), spine),
            (live.column("tension_1"), live.column("tension_2")),
        )
        for chart, ys in zip(self.charts, series, strict=True):
            for s, y in zip(chart.options["series"], ys, strict=True):
                s["data"] = _pairs(t, y)
            chart.update()
        self._shown = live.rows.shape[0]

    def _tables(self, live: Any) -> None:
        trials = [m for m in live.messages if m.kind is MessageKind.TRIAL]
        if len(trials) != len(self.progress.rows):
            self.progress.rows = [{"trial": m.trial + 1, "rms": f"{to_deg(m.values['rms_error']):.3f}",
                                   "max": f"{to_deg(m.values['max_error']):.3f}",
                                   "end": "stopped" if m.values["stopped"] else "completed"}
                                  for m in trials]  # fmt: skip
            self.progress.update()
        events = [m for m in live.messages if m.kind is MessageKind.EVENT]
        if len(events) != len(self.events.rows):
            self.events.rows = [{"seq": i, "time": f"{m.time:.3f}", "kind": m.name, "message": m.text}
                                for i, m in reversed(list(enumerate(events)))]  # fmt: skip
            self.events.update()


async def session_page(screen: Screen, browser: str) -> None:
    """Session: start one, watch it live, pause, stop."""
    ui = _ui()
    ui.label("Session").classes("text-h5")
    pid = screen.browser(browser).patient
    running = screen.live is not None and screen.live.running
    if not running and pid is not None:
        info = await _newest(screen, pid)
        if info is not None:
            _start_panel(screen, browser, pid, info)
    elif not running:
        ui.label("Choose a patient (Patients) to start a session.")
    view = _SessionView(screen, browser)
    view.refresh()
    ui.timer(LIVE_PERIOD, view.refresh)


def _start_panel(screen: Screen, browser: str, pid: str, info: Any) -> None:
    ui = _ui()
    report = screen.checks.get(info.sha256)
    speed = screen.settings.speed
    pace = "in real time" if speed == 1.0 else f"{speed:g} times faster than real time"
    plants = {Plant.SIMULATION.value: f"the simulated plant ({pace})"}
    if screen.settings.bus:
        plants[Plant.DRIVES.value] = f"the drives on {screen.settings.bus}"
    with ui.card() as panel:
        ui.label(f"Prescription version {info.version} of {pid}").classes("text-subtitle1")
        ui.label("check: " + ("not run yet (it runs before the first trial)" if report is None
                              else ("passed" if report.ok else "FAILED: the session will be refused")))  # fmt: skip
        plant = _tag(ui.radio(plants, value=Plant.SIMULATION.value), "plant")

        async def start() -> None:
            where = plants[plant.value]
            if not _allowed(screen, browser) or not await _confirm(
                f"Start the session of patient {pid} on {where}? The device will move.", "Start"
            ):
                return
            s = screen.settings
            spec = LiveSpec(db=screen.db, patient=pid, toml=info.toml, version=info.version,
                            plant=Plant(plant.value), bus=s.bus, speed=s.speed, lock_step=s.lock_step,
                            heartbeat_timeout=s.heartbeat_timeout, checked=bool(report and report.ok))  # fmt: skip
            try:
                screen.start(spec)
            except ValidationError as err:
                ui.notify(str(err), type="negative")
                return
            panel.delete()

        _tag(ui.button("Start the session", icon="play_arrow", on_click=start, color="positive"), "start").props(
            "size=lg"
        )


# ---------------------------------------------------------------------------------------- history
def _figure(history: Any) -> str:
    """The progress figure as a PNG data URL."""
    with tempfile.TemporaryDirectory() as tmp:
        paths = history.plot(Path(tmp) / "history")
        return "data:image/png;base64," + base64.b64encode(paths[0].read_bytes()).decode("ascii")


def _export(screen: Screen, pid: str, fmt: str) -> tuple[bytes, str]:
    """The patient's export as one file (a ZIP when the format writes several)."""
    from tractionlab.clinic.records.export import export

    with tempfile.TemporaryDirectory() as tmp:
        paths = export(screen.store, pid, Path(tmp), fmt)
        if len(paths) == 1:
            return paths[0].read_bytes(), paths[0].name
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for path in paths:
                z.write(path, path.name)
        return buf.getvalue(), f"{pid}_{fmt}.zip"


def _columns(rows: list[dict[str, Any]], key: str) -> list[dict[str, Any]] | None:
    """The table's columns: every field of the rows but the key (None: no rows, NiceGUI's empty table)."""
    if not rows:
        return None
    names = [name for name in rows[0] if name != key or key == "id"]
    return [{"name": n, "label": n, "field": n, "align": "left"} for n in names]


async def history_page(screen: Screen, browser: str) -> None:
    """History: the patient's sessions and trials, the progress figure, the events, export."""
    ui = _ui()
    pid = _need_patient(screen, browser)
    if pid is None:
        return
    history = await _io(lambda: screen.store.history(pid))
    ui.label(f"History of {pid}: {len(history.sessions)} sessions, {len(history.trials)} trials").classes("text-h5")
    sessions = [{"id": s.id, "started": f"{s.started_at:%Y-%m-%d %H:%M}", "version": s.prescription_version,
                 "trials": f"{len(s.trials)}/{s.trials_planned}", "outcome": s.outcome.value, "device": s.device,
                 "start": s.start_note} for s in history.sessions]  # fmt: skip
    _tag(ui.table(rows=sessions, columns=_columns(sessions, "id"), row_key="id", title="Sessions"), "sessions")
    trials = [{"key": f"{t.session_id}-{t.index}", "session": t.session_id, "trial": t.index + 1,
               "mse": "-" if t.mse_gamma is None else f"{t.mse_gamma:.3e}", "rms": f"{to_deg(t.rms_error):.3f}",
               "max": f"{to_deg(t.max_error):.3f}", "traction": f"{t.max_traction:.0f}", "outcome": t.outcome.value,
               "events": len(t.events)} for t in history.trials]  # fmt: skip
    ui.table(
        rows=trials, columns=_columns(trials, "key"), row_key="key", title="Trials (MSE rad², errors deg, traction N)"
    )
    if history.trials:
        ui.image(await _io(lambda: _figure(history))).classes("w-[56rem]").props("no-transition no-spinner")
    events = [{"key": f"{t.session_id}-{t.index}-{e.seq}", "session": t.session_id, "trial": t.index + 1,
               "time": f"{e.time:.3f}", "kind": e.kind, "message": e.message}
              for t in history.trials for e in t.events]  # fmt: skip
    _tag(ui.table(rows=events, columns=_columns(events, "key"), row_key="key", title="Safety events"), "history-events")
    with ui.row().classes("items-center"):
        fmt = ui.select(list(EXPORT_FORMATS), value=EXPORT_FORMATS[0], label="Export format").classes("w-40")

        async def download() -> None:
            if not _allowed(screen, browser):
                return
            content, name = await _io(lambda: _export(screen, pid, fmt.value))
            ui.download.content(content, name)

        _tag(ui.button("Export", icon="download", on_click=download), "export")
