"""``tractionlab ui``: the therapist's screen in the browser (a thin layer over :mod:`tractionlab.ui`).

The ``ui`` extra's packages (NiceGUI, argon2-cffi) and the record store's (the ``clinic``
extra) are imported only when the command runs.
"""

from __future__ import annotations

import argparse
import getpass
import sys
from typing import Any

from tractionlab.core.validation import ValidationError

__all__ = ["add_command"]


def _need_ui() -> None:
    try:
        import argon2  # noqa: F401
        import nicegui  # noqa: F401
    except ImportError as err:
        raise ValidationError(
            "tractionlab ui", getattr(err, "name", None) or str(err), "the ui extra: pip install 'tractionlab[ui]'"
        ) from None


def _ask(prompt: str) -> str:
    """A password from the terminal (not shown), or a line of standard input when it is not a terminal."""
    if sys.stdin.isatty():
        return getpass.getpass(prompt)
    line = sys.stdin.readline()
    return line.rstrip("\n")


def _set_password(args: argparse.Namespace) -> int:
    from tractionlab.ui.security import PasswordFile, default_password_file

    passwords = PasswordFile(args.password_file or default_password_file())
    old = _ask("current password: ") if passwords.is_set else None
    new = _ask("new password: ")
    if new != _ask("the new password again: "):
        raise ValidationError("password", "(not shown)", "the same password twice")
    path = passwords.set(new, old=old)
    print(f"tractionlab ui: password set (its Argon2id hash in {path}, readable by its owner only)")
    return 0


def _cmd_ui(args: argparse.Namespace) -> int:
    _need_ui()
    if args.set_password:
        return _set_password(args)
    from tractionlab.ui.app import serve
    from tractionlab.ui.screen import UiSettings
    from tractionlab.ui.security import default_password_file

    if args.bus is not None:
        from tractionlab.device.master import BusSpec

        BusSpec.parse(args.bus)  # a bad bus is refused now, not when a session starts
    settings = UiSettings(
        db=args.db, bus=args.bus, host=args.host, port=args.port,
        password_file=args.password_file or default_password_file(), session_timeout=60.0 * args.session_minutes,
        speed=args.speed, lock_step=args.lock_step, heartbeat_timeout=args.heartbeat_timeout,
    )  # fmt: skip
    serve(settings)
    return 0


def add_command(subparsers: Any) -> None:
    """Add ``tractionlab ui`` to the main parser's ``subparsers``.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The ``tractionlab`` parser's subcommands.
    """
    cmd = subparsers.add_parser(
        "ui", help="the therapist's screen in the browser: patients, prescriptions, check, live sessions, history",
        description="Starts a local web application and prints its address. It binds to 127.0.0.1 unless --host "
        "says otherwise; another address needs a password set first (--set-password), and then every browser logs "
        "in. Sessions run in their own thread (the simulated plant) or process (the drives, with --bus); closing "
        "the page does not stop them, a stop does, and losing this process stops them in a controlled way.",
    )  # fmt: skip
    cmd.add_argument(
        "--db",
        default=None,
        metavar="FILE_OR_URL",
        help="the record store (default: $TRACTIONLAB_DB, else records.sqlite in the user's data folder)",
    )
    cmd.add_argument(
        "--bus",
        default=None,
        help="the drives' bus: virtual[:NAME] (the simulated drives) or "
        "socketcan:CHANNEL (default: none, the simulated plant only)",
    )
    cmd.add_argument("--host", default="127.0.0.1", help="address to bind to (default 127.0.0.1)")
    cmd.add_argument("--port", type=int, default=8080, help="port (default 8080)")
    cmd.add_argument("--set-password", action="store_true", help="set the screen's password (asked twice) and exit")
    cmd.add_argument(
        "--password-file",
        default=None,
        metavar="FILE",
        help="where the password's hash is kept (default: $TRACTIONLAB_UI_PASSWORD_FILE, else ui_password "
        "in the user's configuration folder)",
    )
    cmd.add_argument(
        "--session-minutes",
        type=float,
        default=30.0,
        help="minutes without an action before a login expires (default 30)",
    )
    cmd.add_argument(
        "--speed", type=float, default=1.0, help="the simulated plant's speed-up over real time (default 1)"
    )
    cmd.add_argument(
        "--heartbeat-timeout",
        type=float,
        default=2.0,
        help="seconds without this process's heartbeat before a session stops itself (default 2)",
    )
    cmd.add_argument(
        "--lock-step",
        action="store_true",
        help="the simulated drives in lock-step without deadlines (a loaded machine; never a real device)",
    )
    cmd.set_defaults(run=_cmd_ui)  # fmt: skip
