"""The therapist's screen: a local web application (NiceGUI) over the record store and the sessions.

:func:`serve` runs it (``tractionlab ui``): one :class:`~tractionlab.ui.screen.Screen` for the
process, and every page built by :func:`tractionlab.ui.pages.root` (the login when one is needed,
else the header and the pages as NiceGUI sub-pages).
"""

from __future__ import annotations

import secrets
import shutil
import tempfile
from pathlib import Path

from tractionlab.clinic.records import Store
from tractionlab.ui import pages
from tractionlab.ui.screen import Screen, UiSettings
from tractionlab.ui.security import PasswordFile, check_bind

__all__ = ["serve"]


def serve(settings: UiSettings) -> None:
    """Run the screen until the process is stopped (Ctrl-C: a running session is stopped first).

    Parameters
    ----------
    settings : UiSettings

    Raises
    ------
    ValidationError
        A non-local address without a password, a store that cannot be opened.
    """
    check_bind(settings.host, PasswordFile(settings.password_file))
    from nicegui import app, ui
    from nicegui.storage import Storage

    store = Store.open(settings.db)
    screen = Screen(settings, store)
    Storage.path = Path(tempfile.mkdtemp(prefix="tractionlab-ui-"))  # NiceGUI's own files: not in the working folder
    app.storage = Storage()
    app.on_shutdown(lambda: screen.close())
    app.on_shutdown(lambda: shutil.rmtree(Storage.path, ignore_errors=True))
    print(f"tractionlab ui: http://{settings.host}:{settings.port} (records: {store.location.shown})", flush=True)
    ui.run(
        lambda: pages.root(screen), host=settings.host, port=settings.port, title="tractionlab", reload=False,
        show=False, storage_secret=secrets.token_urlsafe(32), show_welcome_message=False, favicon="🦵",
    )  # fmt: skip
