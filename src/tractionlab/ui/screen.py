"""What the whole screen shares: its settings, the record store, the logins, the one live session.

:class:`Screen` is built once per process (:func:`tractionlab.ui.app.serve`); the pages
(:mod:`tractionlab.ui.pages`) read and change it. The session's loop never runs here
(:mod:`tractionlab.ui.live`): this process's event loop only beats the heartbeat the loop watches,
and reads what it sends.
"""

from __future__ import annotations

import asyncio
import contextlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tractionlab.clinic.records import Store
from tractionlab.clinic.session import CheckReport
from tractionlab.control.safety import Request
from tractionlab.core import validation as v
from tractionlab.core.validation import ValidationError
from tractionlab.ui.live import LiveSession, LiveSpec
from tractionlab.ui.security import Logins, PasswordFile

__all__ = ["BrowserState", "Screen", "UiSettings"]


@dataclass(frozen=True)
class UiSettings:
    """How ``tractionlab ui`` runs.

    Parameters
    ----------
    db : str
        The record store (a SQLite file or a PostgreSQL URL; None: the default location).
    bus : str or None
        The drives' bus (``virtual[:NAME]``, ``socketcan:CHANNEL``); None: the simulated plant only.
    host : str
        The address to bind to (loopback unless a password is set).
    port : int
        The port.
    password_file : path
        The password's hash (:class:`~tractionlab.ui.security.PasswordFile`).
    session_timeout : float
        s without an action before a login expires.
    heartbeat_timeout : float
        s without the screen's heartbeat before a session stops itself.
    speed : float
        Wall-time speed-up of the simulated plant (1: real time; a demonstration may run faster).
    lock_step : bool
        The simulated drives in lock-step without deadlines (a loaded test machine; refused on a real device).
    """

    db: str | None
    bus: str | None = None
    host: str = "127.0.0.1"
    port: int = 8080
    password_file: Path = Path("ui_password")
    session_timeout: float = 1800.0
    heartbeat_timeout: float = 2.0
    speed: float = 1.0
    lock_step: bool = False

    def __post_init__(self) -> None:
        port = v.integer("--port", self.port, minimum=1)
        if port > 65535:
            raise ValidationError("--port", port, "a port in [1, 65535]")
        v.positive("--session-minutes", self.session_timeout)
        v.positive("--heartbeat-timeout", self.heartbeat_timeout)
        v.positive("--speed", self.speed)
        object.__setattr__(self, "password_file", Path(self.password_file))


@dataclass
class BrowserState:
    """What one browser works on (kept in this process only, never on disk).

    Attributes
    ----------
    patient : str or None
        The patient chosen.
    draft : dict or None
        The prescription form's values being edited, and ``draft_patient`` whose they are.
    """

    patient: str | None = None
    draft: dict[str, Any] | None = None
    draft_patient: str | None = None


@dataclass(eq=False)
class Screen:
    """The screen's shared state (one per process).

    Parameters
    ----------
    settings : UiSettings
    store : Store
        Open for the screen's lifetime.
    """

    settings: UiSettings
    store: Store
    logins: Logins = field(init=False)
    live: LiveSession | None = None
    browsers: dict[str, BrowserState] = field(default_factory=dict)
    checks: dict[str, CheckReport] = field(default_factory=dict)
    _beating: bool = False

    def __post_init__(self) -> None:
        self.logins = Logins(PasswordFile(self.settings.password_file), self.settings.session_timeout)

    @property
    def db(self) -> str:
        """The store's location as the session's loop opens it."""
        location = self.store.location
        return location.url.render_as_string(hide_password=False) if location.path is None else str(location.path)

    def browser(self, browser: str) -> BrowserState:
        """The state of ``browser`` (created on first use)."""
        return self.browsers.setdefault(browser, BrowserState())

    def start(self, spec: LiveSpec) -> LiveSession:
        """Start a live session (refused while one runs: the device runs one session at a time)."""
        if self.live is not None and self.live.running:
            raise ValidationError("session", "running", "no session running (stop or finish it first)")
        self.live = LiveSession(spec)
        return self.live

    def request(self, request: Request | str) -> float | None:
        """The operator's request to the running session (None: no session runs)."""
        if self.live is None or not self.live.running:
            return None
        return self.live.post(request)

    async def beat(self, period: float = 0.25) -> None:
        """The heartbeat of the screen's event loop, as long as the process lives."""
        while True:
            with contextlib.suppress(Exception):
                if self.live is not None:
                    self.live.beat()
                    if self.live.running:
                        self.live.poll()
            await asyncio.sleep(period)

    def ensure_beating(self) -> None:
        """Start :meth:`beat` once (from the first page: the event loop runs then)."""
        if not self._beating:
            from nicegui import background_tasks

            self._beating = True
            background_tasks.create(self.beat(), name="tractionlab heartbeat")

    def close(self, wait: float = 30.0) -> None:
        """At the end of the process: a running session is stopped through its supervisor and waited for."""
        if self.live is not None and self.live.running:
            self.live.post(Request.STOP)
            self.live.join(wait)  # the ramp-down ends, the trial is recorded
        self.store.close()
