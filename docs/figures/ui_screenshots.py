"""The screenshots of the therapist's screen in docs/guide/ui.md (docs/figures/ui_*.png).

Starts ``tractionlab ui`` on a fresh record store in a temporary folder, drives it in headless
Chromium (Playwright for Python, Debian's ``chromium``) through a therapist's visit and saves one
screenshot of each page::

    python docs/figures/ui_screenshots.py [--out docs/figures] [--chromium /usr/bin/chromium]

Needs the ``ui``, ``clinic`` extras; about a minute (two short sessions run at four times real time).
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import tomli_w
from playwright.sync_api import Page, expect, sync_playwright

from tractionlab.clinic.records import PatientInfo, Store

#: A demonstration plan: three 10 s trials of a faded-in 8 deg pendulum with intermittent traction.
DEMO = {
    "patient": {"body_mass": 78.0, "height": 1.76, "sex": "male", "age": 52},
    "limits": {"side_bending_deg": 12.0, "extension_deg": 25.0, "velocity_deg_s": 20.0, "acceleration_deg_s2": 60.0,
               "tracking_error_deg": 3.0},
    "motion": {"alpha_deg": 20.0, "type": "pendulum", "amplitude_deg": 8.0, "period_s": 5.0, "fade_in_s": 2.5},
    "traction": {"mode": "intermittent", "hold_force_percent_bw": 20.0, "rest_force_percent_bw": 10.0,
                 "max_percent_bw": 40.0, "hold_time": 2.5, "rest_time": 1.5, "transition": 0.5, "ramp_up": 1.5,
                 "hold": 7.0, "ramp_down": 1.5, "rate_n_s": 200.0},
    "session": {"trials": 3, "trial_duration_s": 10.0, "dt_s": 0.01},
    "simulation": {"seed": 1, "gamma_noise_deg": 0.02, "initial_error_deg": 0.2},
}  # fmt: skip


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _screen(tmp: Path, port: int) -> subprocess.Popen:
    env = {k: v for k, v in os.environ.items() if k != "PYTEST_CURRENT_TEST"} | {"MPLBACKEND": "Agg"}
    cmd = [sys.executable, "-m", "tractionlab.app.cli", "ui", "--db", str(tmp / "records.sqlite"), "--port", str(port),
           "--password-file", str(tmp / "pw"), "--speed", "4"]  # fmt: skip
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, cwd=tmp)
    for _ in range(300):
        with socket.socket() as s:
            if s.connect_ex(("127.0.0.1", port)) == 0:
                return proc
        time.sleep(0.2)
    proc.kill()
    raise SystemExit("tractionlab ui did not start")


def _seed(db: Path) -> None:
    """Three patients; P-001 with the demonstration plan stored."""
    with Store.open(db) as store:
        store.add_patient(PatientInfo("P-001", sex="male", body_mass=78.0, height=1.76, notes="low back pain, L4-L5"))
        store.add_patient(PatientInfo("P-002", sex="female", body_mass=61.0, height=1.64))
        store.add_patient(PatientInfo("P-017", sex="female", body_mass=70.5, height=1.70, notes="second series"))
        store.add_prescription("P-001", tomli_w.dumps(DEMO), source="docs/figures/ui_screenshots.py")


def _quiet(page: Page) -> None:
    """Remove the notifications before a screenshot."""
    page.evaluate("document.querySelectorAll('.q-notification').forEach(n => n.remove())")


def _go(page: Page, name: str) -> None:
    page.locator("header").get_by_role("button", name=name).click()
    page.wait_for_timeout(600)


def _session(page: Page, *, stop_after: float | None, out: Path | None) -> None:
    _go(page, "Session")
    page.get_by_test_id("start").click()
    page.get_by_test_id("confirm").click()
    expect(page.get_by_test_id("trial")).to_contain_text("trial 1 of 3", timeout=120_000)
    if stop_after is not None:
        page.wait_for_timeout(1000 * stop_after)
        if out is not None:
            _quiet(page)
            page.screenshot(path=out / "ui_session.png")
        page.get_by_test_id("stop").click()
    status = page.get_by_test_id("status")
    while "ended:" not in status.inner_text():
        page.wait_for_timeout(300)


def shoot(out: Path, chromium: Path) -> list[Path]:
    """Run the visit; returns the screenshots written."""
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as folder, sync_playwright() as p:
        tmp = Path(folder)
        _seed(tmp / "records.sqlite")
        port = _free_port()
        proc = _screen(tmp, port)
        browser = p.chromium.launch(executable_path=str(chromium), headless=True)
        try:
            page = browser.new_page(viewport={"width": 1400, "height": 900})
            page.set_default_timeout(60_000)
            page.goto(f"http://127.0.0.1:{port}/patients")
            page.get_by_role("cell", name="P-001", exact=True).click()
            page.wait_for_timeout(500)
            page.screenshot(path=out / "ui_patients.png")
            _go(page, "Check")
            expect(page.get_by_test_id("verdict")).to_contain_text("feasible", timeout=120_000)
            page.screenshot(path=out / "ui_check.png")
            _session(page, stop_after=None, out=None)  # a whole session: the history's first
            page.get_by_role("button", name="New session").click()
            page.wait_for_timeout(1500)
            _session(page, stop_after=4.0, out=out)  # the second, stopped in its second trial
            _go(page, "History")
            page.wait_for_timeout(2500)
            _quiet(page)
            page.screenshot(path=out / "ui_history.png", full_page=True)
            _go(page, "Prescription")
            field = page.get_by_test_id("field-limits.side_bending_deg")
            field.fill("20")
            field.press("Tab")
            page.wait_for_timeout(800)
            _quiet(page)
            page.screenshot(path=out / "ui_prescription.png")
        finally:
            browser.close()
            proc.terminate()
            proc.wait(30)
    return [out / f"ui_{name}.png" for name in ("patients", "prescription", "check", "session", "history")]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default=str(Path(__file__).parent), help="folder of the PNGs (default: this one)")
    parser.add_argument("--chromium", default="/usr/bin/chromium", help="the browser (default: Debian's)")
    args = parser.parse_args()
    for path in shoot(Path(args.out), Path(args.chromium)):
        print(f"wrote {path} ({path.stat().st_size // 1024} KiB)")


if __name__ == "__main__":
    main()
