"""The prescription form: every field of the prescription format, with its unit and limits.

The form is data (:data:`FIELDS`): one :class:`FormField` per key of a prescription file
(:mod:`tractionlab.clinic.prescription`), in the file's units (degrees, N, s, mm). The screen
builds its inputs from it; :func:`to_document` turns the inputs' values into the TOML document,
which the one strict parser validates (:func:`validate`): its :class:`ValidationError` names the
field, and :func:`field_of` maps that name to the input beside which the error is shown. The
limits shown are the device's bounds (:mod:`tractionlab.model.device`) and the parser's ranges.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from enum import StrEnum
from typing import Any

import tomli_w

from tractionlab.clinic.prescription import Prescription, parse_prescription
from tractionlab.control.traction import TRACTION_MODES
from tractionlab.core.units import to_deg
from tractionlab.core.validation import ValidationError
from tractionlab.model.device import (
    DEVICE_ACCELERATION,
    DEVICE_EXTENSION,
    DEVICE_SIDE_BENDING,
    DEVICE_TENSION_MAX,
    DEVICE_TRACTION_MAX,
    DEVICE_VELOCITY,
)
from tractionlab.model.robot import STANDARD_GRAVITY

__all__ = ["FIELDS", "FORCE_UNITS", "FieldKind", "FormField", "FormResult", "default_values", "field_of",
           "from_document", "to_document", "to_text", "unit_of", "validate", "visible"]  # fmt: skip


class FieldKind(StrEnum):
    """How a field is entered."""

    NUMBER = "number"  # a real number
    INTEGER = "integer"  # a whole number
    CHOICE = "choice"  # one of ``choices``
    NUMBERS = "numbers"  # a fixed count of numbers, "a, b" (gains' pairs, anchors' points)
    WAYPOINTS = "waypoints"  # pairs "t, gamma; t, gamma; ..."
    TEXT = "text"  # a text (a file name)


#: The traction table's force units: newtons, or percent of the patient's body weight.
FORCE_UNITS = ("N", "% BW")


@dataclass(frozen=True)
class FormField:
    """One input of the prescription form.

    Attributes
    ----------
    table : str
        The TOML table (``"traction"``, ``"simulation.disturbance"``).
    key : str
        The key in that table; for a traction force, its stem (``set_force``; ``max`` for the
        maximum), written with ``_percent_bw`` (or ``max_n``) as the force unit says.
    label : str
        For a person.
    unit : str
        The unit of the value entered ("" for none).
    kind : FieldKind
    required : bool
        The parser needs it (an empty optional field takes the parser's default).
    default : Any
        The value of a new prescription (None: empty).
    limit : str
        The range allowed, for a person (the device's bound where there is one).
    choices : tuple of str
        The choices of a ``CHOICE`` field.
    size : int
        How many numbers a ``NUMBERS`` field takes.
    when : tuple
        ``(field name, values)``: shown (and written) only while that field has one of the values.
    force : bool
        A traction force (its unit is the traction table's force unit).
    """

    table: str
    key: str
    label: str
    unit: str = ""
    kind: FieldKind = FieldKind.NUMBER
    required: bool = True
    default: Any = None
    limit: str = ""
    choices: tuple[str, ...] = ()
    size: int = 0
    when: tuple[str, tuple[str, ...]] | None = None
    force: bool = False

    @property
    def name(self) -> str:
        """``table.key``: the field's name in the form (and, for most fields, in the parser's errors)."""
        return f"{self.table}.{self.key}"


_F, _K = FormField, FieldKind
_MODE = "traction.mode"
_TYPE = "motion.type"


def _mode(*modes: str) -> tuple[str, tuple[str, ...]]:
    return (_MODE, modes)


def _force(key: str, label: str, default: float | None, *modes: str, required: bool = True) -> FormField:
    return _F("traction", key, label, "", default=default, force=True, required=required,
              when=_mode(*modes) if modes else None,
              limit=f">= 0, at most {DEVICE_TRACTION_MAX:g} N (the device's 90 kgf)")  # fmt: skip


_TIMES = "s, >= 0"
#: Every field of the form, table by table, in the order of the prescription format.
FIELDS: tuple[FormField, ...] = (
    _F("patient", "body_mass", "Body mass", "kg", default=None, limit="20 to 300 kg"),
    _F("patient", "height", "Height", "m", default=None, limit="1.0 to 2.5 m"),
    _F("patient", "sex", "Sex (de Leva's leg tables)", kind=_K.CHOICE, choices=("male", "female")),
    _F("patient", "age", "Age", "years", required=False, limit="0 to 120 years"),
    _F("limits", "side_bending_deg", "Side bending, at most", "deg", default=12.0,
       limit=f"(0, {to_deg(DEVICE_SIDE_BENDING):g}] deg (the device's)"),
    _F("limits", "extension_deg", "Extension, at most", "deg", default=25.0,
       limit=f"[0, {to_deg(DEVICE_EXTENSION):g}] deg (the device's)"),
    _F("limits", "velocity_deg_s", "Side-bending velocity, at most", "deg/s", default=20.0, required=False,
       limit=f"(0, {to_deg(DEVICE_VELOCITY):g}] deg/s (the device's)"),
    _F("limits", "acceleration_deg_s2", "Side-bending acceleration, at most", "deg/s²", default=60.0, required=False,
       limit=f"(0, {to_deg(DEVICE_ACCELERATION):g}] deg/s² (the device's)"),
    _F("limits", "tracking_error_deg", "Tracking error, at most", "deg", default=3.0, required=False,
       limit="(0, 10] deg"),
    _F("motion", "alpha_deg", "Extension during the session", "deg", default=20.0, limit="[0, the extension limit]"),
    _F("motion", "type", "Motion", kind=_K.CHOICE, default="pendulum", choices=("pendulum", "min_jerk", "csv")),
    _F("motion", "amplitude_deg", "Amplitude", "deg", default=10.0, when=(_TYPE, ("pendulum",)),
       limit="(0, 90] deg, inside the side-bending limit"),
    _F("motion", "period_s", "Period", "s", default=10.0, when=(_TYPE, ("pendulum",)), limit="0.1 to 3600 s"),
    _F("motion", "fade_in_s", "Fade-in", "s", default=5.0, required=False, when=(_TYPE, ("pendulum",)),
       limit="0 to 3600 s (default: one period)"),
    _F("motion", "waypoints", "Waypoints (t, gamma; ...)", "s, deg", kind=_K.WAYPOINTS, when=(_TYPE, ("min_jerk",)),
       default="0, 0; 4, 8; 8, 0", limit="from t = 0 s, times increasing"),
    _F("motion", "file", "Trajectory file (CSV t_s, gamma_deg)", kind=_K.TEXT, when=(_TYPE, ("csv",)),
       limit="an absolute path on this machine"),
    _F("traction", "mode", "Traction", kind=_K.CHOICE, default="intermittent", choices=tuple(TRACTION_MODES)),
    _F("traction", "force_unit", "Forces in", kind=_K.CHOICE, default="% BW", choices=FORCE_UNITS),
    _force("set_force", "Force", 200.0, "constant"),
    _force("hold_force", "Hold force", 25.0, "intermittent"),
    _force("rest_force", "Rest force", 10.0, "intermittent"),
    _F("traction", "hold_time", "Hold time", "s", default=6.0, when=_mode("intermittent"), limit="s, > 0"),
    _F("traction", "rest_time", "Rest time", "s", default=3.0, when=_mode("intermittent"), limit="s, > 0"),
    _force("mean", "Mean force", 200.0, "harmonic"),
    _force("amplitude", "Force amplitude", 50.0, "harmonic"),
    _F("traction", "frequency", "Frequency", "Hz", default=0.1, when=_mode("harmonic"), limit="(0, 1] Hz"),
    _force("start_force", "Start force", 100.0, "steps"),
    _force("end_force", "End force", 250.0, "steps"),
    _F("traction", "steps", "Steps", kind=_K.INTEGER, default=3, when=_mode("steps"), limit=">= 1"),
    _F("traction", "transition", "Transition", "s", default=1.0, required=False, when=_mode("intermittent", "steps"),
       limit=_TIMES),
    _F("traction", "ramp_up", "Ramp-up", "s", default=2.0, required=False, limit=_TIMES),
    _F("traction", "hold", "Hold (treatment)", "s", default=16.0, limit="s, > 0"),
    _F("traction", "ramp_down", "Ramp-down", "s", default=2.0, required=False, limit=_TIMES),
    _force("max", "Traction at the brace, at most", 40.0),
    _F("traction", "rate_n_s", "Traction rate, at most", "N/s", default=200.0, required=False, limit="(0, 1e5] N/s"),
    _F("session", "trials", "Trials", kind=_K.INTEGER, default=6, limit="1 to 100"),
    _F("session", "trial_duration_s", "Trial duration", "s", default=20.0, limit="10 to 200000 control periods"),
    _F("session", "dt_s", "Control period", "s", default=0.005, required=False, limit="0.0001 to 0.05 s"),
    _F("gains", "L", "Learning gain L", kind=_K.NUMBERS, size=2, default="100, 70", required=False, limit="0 to 1e5"),
    _F("gains", "lam", "Forgetting lambda", default=0.4, required=False, limit="0 to 10"),
    _F("gains", "L2", "Feedback gain L2", kind=_K.NUMBERS, size=2, default="300, 120", required=False,
       limit="0 to 1e5"),
    _F("gains", "L3", "Feedback gain L3", kind=_K.NUMBERS, size=2, default="60, 24", required=False,
       limit="0 to 1e5"),
    _F("gains", "rate", "Gain ramp rate", "1/s", default=0.5, required=False, limit="(0, 1000] 1/s"),
    _F("safety", "stop_ramp_s", "Stop ramp-down", "s", default=2.0, required=False, limit="(0, 30] s"),
    _F("safety", "stale_s", "Sensor age, at most", "s", default=0.02, required=False, limit="(0, 0.02] s"),
    _F("safety", "jump_deg", "Side-bending jump, at most", "deg", default=2.0, required=False, limit="(0, 2] deg"),
    _F("safety", "length_tolerance_mm", "Cable-length tolerance", "mm", default=5.0, required=False,
       limit="(0, 5] mm"),
    _F("safety", "tension_min_n", "Cable tension, at least", "N", required=False, limit="> 0 N (default 10 N)"),
    _F("safety", "tension_max_n", "Cable tension, at most", "N", required=False,
       limit=f"(tension_min, {DEVICE_TENSION_MAX:g}] N (the device's)"),
    _F("simulation", "seed", "Seed", kind=_K.INTEGER, default=1, required=False, limit="a whole number >= 0"),
    _F("simulation", "gamma_noise_deg", "Side-bending sensor noise", "deg", default=0.02, required=False,
       limit="0 to 2 deg"),
    _F("simulation", "initial_error_deg", "Initial error", "deg", default=0.2, required=False, limit="0 to 5 deg"),
    *(
        _F("simulation.disturbance", key, f"Disturbance: {key.replace('_', ' ')}", unit, default=d, required=False,
           limit="-1000 to 1000")
        for key, unit, d in (("viscous", "N m s", 0.5), ("coulomb", "N m", 0.3), ("coulomb_velocity", "rad/s", None),
                             ("bias", "N m", None), ("amplitude", "N m", None), ("frequency", "Hz", None),
                             ("phase", "rad", None))
    ),
    _F("device", "anchor_1", "Anchor A1 (x, y, z)", "m", kind=_K.NUMBERS, size=3, required=False,
       limit="-10 to 10 m each (default: the paper's)"),
    _F("device", "anchor_2", "Anchor A2 (x, y, z)", "m", kind=_K.NUMBERS, size=3, required=False,
       limit="-10 to 10 m each (default: the paper's)"),
)  # fmt: skip
_BY_NAME = {f.name: f for f in FIELDS}


def unit_of(field: FormField, values: Mapping[str, Any]) -> str:
    """The unit shown for ``field`` (a traction force's is the table's force unit).

    Parameters
    ----------
    field : FormField
    values : mapping
        The form's values by field name.

    Returns
    -------
    str
    """
    return str(values.get("traction.force_unit") or "N") if field.force else field.unit


def visible(field: FormField, values: Mapping[str, Any]) -> bool:
    """Whether ``field`` applies with these values (its ``when``).

    Parameters
    ----------
    field : FormField
    values : mapping
        The form's values by field name.

    Returns
    -------
    bool
    """
    return field.when is None or values.get(field.when[0]) in field.when[1]


def default_values(patient: Any = None) -> dict[str, Any]:
    """The values of a new prescription (the patient's body mass, height and sex when known).

    Parameters
    ----------
    patient : PatientInfo, optional
        The patient of the record store.

    Returns
    -------
    dict
        Field name -> value (None: empty).
    """
    values = {f.name: f.default for f in FIELDS}
    if patient is not None:
        values["patient.body_mass"] = patient.body_mass
        values["patient.height"] = patient.height
        values["patient.sex"] = str(patient.sex) if str(patient.sex) in ("male", "female") else None
    return values


def _numbers(field: FormField, text: Any) -> list[float]:
    """``"a, b, ..."`` as the field's count of numbers."""
    parts = [p.strip() for p in str(text).replace(";", ",").split(",") if p.strip()]
    try:
        numbers = [float(p) for p in parts]
    except ValueError:
        numbers = []
    if len(numbers) != field.size or not all(math.isfinite(x) for x in numbers):
        raise ValidationError(field.name, text, f"{field.size} numbers separated by commas")
    return numbers


def _waypoints(field: FormField, text: Any) -> list[list[float]]:
    """``"t, g; t, g; ..."`` as ``[[t, g], ...]``."""
    rows = [r for r in str(text).split(";") if r.strip()]
    pair = FormField(field.table, field.key, field.label, kind=FieldKind.NUMBERS, size=2)
    try:
        return [_numbers(pair, r) for r in rows]
    except ValidationError:
        raise ValidationError(field.name, text, "waypoints 't_s, gamma_deg; t_s, gamma_deg; ...'") from None


def _value(field: FormField, value: Any) -> Any:
    """The TOML value of one input (None: not written)."""
    if value is None or (isinstance(value, str) and not value.strip()):
        return None
    if field.kind is FieldKind.NUMBERS:
        return _numbers(field, value)
    if field.kind is FieldKind.WAYPOINTS:
        return _waypoints(field, value)
    if field.kind is FieldKind.INTEGER:
        if isinstance(value, float) and value.is_integer():
            return int(value)
        return value  # the parser names the field and says a whole number
    if field.kind is FieldKind.NUMBER and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    return value


def _key(field: FormField, values: Mapping[str, Any]) -> str:
    """The key written for ``field`` (a traction force's with its unit)."""
    if not field.force:
        return field.key
    percent = values.get("traction.force_unit") == "% BW"
    if field.key == "max":
        return "max_percent_bw" if percent else "max_n"
    return f"{field.key}_percent_bw" if percent else field.key


def to_document(values: Mapping[str, Any]) -> dict[str, Any]:
    """The TOML document of the form's values (hidden and empty optional fields left out).

    Parameters
    ----------
    values : mapping
        Field name -> the input's value.

    Returns
    -------
    dict
        The document, table by table, in the file's units.

    Raises
    ------
    ValidationError
        For an input that is not even of its kind (a pair that is not two numbers), naming it.
    """
    doc: dict[str, Any] = {}
    for field in FIELDS:
        if field.name == "traction.force_unit" or not visible(field, values):
            continue
        value = _value(field, values.get(field.name))
        if value is None:
            continue
        table = doc
        for part in field.table.split("."):
            table = table.setdefault(part, {})
        table[_key(field, values)] = value
    return doc


def _entered(field: FormField, value: Any) -> Any:
    """A document's value as the input shows it."""
    if field.kind is FieldKind.NUMBERS and isinstance(value, list):
        return ", ".join(f"{x:g}" for x in value)
    if field.kind is FieldKind.WAYPOINTS and isinstance(value, list):
        return "; ".join(", ".join(f"{x:g}" for x in row) for row in value)
    return value


def from_document(doc: Mapping[str, Any]) -> tuple[dict[str, Any], list[str]]:
    """The form's values of a TOML document, and the keys the form cannot show (kept out).

    Parameters
    ----------
    doc : mapping
        A prescription's TOML document.

    Returns
    -------
    values : dict
        Field name -> value.
    left : list of str
        The dotted names of the document's values that no input shows.
    """
    values: dict[str, Any] = {f.name: None for f in FIELDS}
    doc = _one_force_unit(doc)
    traction = doc.get("traction", {}) if isinstance(doc.get("traction"), dict) else {}
    percent = any(str(k).endswith("_percent_bw") for k in traction)
    values["traction.force_unit"] = "% BW" if percent else "N"
    known: set[str] = set()
    for field in FIELDS:
        table: Any = doc
        for part in field.table.split("."):
            table = table.get(part, {}) if isinstance(table, dict) else {}
        key = _key(field, values)
        if isinstance(table, dict) and key in table:
            values[field.name] = _entered(field, table[key])
            known.add(f"{field.table}.{key}")
    left = sorted(n for n in _leaves(doc) if n not in known)
    return values, left


def _one_force_unit(doc: Mapping[str, Any]) -> dict[str, Any]:
    """The document with every traction force in newtons when its table mixes N and % BW (the form
    has one unit for the table; the patient's body mass converts them, as the parser does)."""
    out = dict(doc)
    traction = doc.get("traction")
    body_mass = doc.get("patient", {}).get("body_mass") if isinstance(doc.get("patient"), dict) else None
    if not isinstance(traction, dict) or not isinstance(body_mass, int | float):
        return out
    stems = {f.key for f in FIELDS if f.force}
    percent = [k for k in traction if k.endswith("_percent_bw") and k.removesuffix("_percent_bw") in stems]
    newton = [k for k in traction if k in stems - {"max"} or k == "max_n"]
    if not percent or not newton:
        return out
    weight = float(body_mass) * STANDARD_GRAVITY
    table = dict(traction)
    for key in percent:
        stem = key.removesuffix("_percent_bw")
        value = table.pop(key)
        if isinstance(value, int | float):
            table["max_n" if stem == "max" else stem] = float(value) / 100.0 * weight
    out["traction"] = table
    return out


def _leaves(doc: Mapping[str, Any], where: str = "") -> list[str]:
    """The dotted names of a document's values."""
    out: list[str] = []
    for key, value in doc.items():
        name = f"{where}.{key}" if where else str(key)
        out += _leaves(value, name) if isinstance(value, dict) else [name]
    return out


def field_of(error_field: str) -> str | None:
    """The form's field of a parser error's field name (None: no input of its own).

    Parameters
    ----------
    error_field : str
        :attr:`ValidationError.field` (``traction.max_percent_bw``, ``gains.L[0]``).

    Returns
    -------
    str or None
    """
    name = error_field.split("[", 1)[0]
    if name in _BY_NAME:
        return name
    table, _, key = name.rpartition(".")
    for stem in (key.removesuffix("_percent_bw"), key.removesuffix("_n")):
        if f"{table}.{stem}" in _BY_NAME:
            return f"{table}.{stem}"
    if name == "traction.body_mass":
        return "patient.body_mass"
    if name.startswith("device.") and f"device.{key}" in _BY_NAME:
        return f"device.{key}"
    return None


@dataclass(frozen=True)
class FormResult:
    """The form validated.

    Attributes
    ----------
    prescription : Prescription or None
        The prescription (None when a field is bad).
    document : dict
        The TOML document of the values (as far as it could be built).
    error : ValidationError or None
        The parser's first error.
    field : str or None
        The form's field to show it beside (None: shown above the form).
    """

    prescription: Prescription | None
    document: dict[str, Any]
    error: ValidationError | None = None
    field: str | None = None

    @property
    def ok(self) -> bool:
        """True when the prescription is valid."""
        return self.error is None


def validate(values: Mapping[str, Any], *, source: str = "tractionlab ui") -> FormResult:
    """Build the document of ``values`` and parse it with the prescription's strict parser.

    Parameters
    ----------
    values : mapping
        Field name -> the input's value.
    source : str
        The prescription's source (shown in its check).

    Returns
    -------
    FormResult
    """
    doc: dict[str, Any] = {}
    try:
        doc = to_document(values)
        return FormResult(parse_prescription(doc, source=source), doc)
    except ValidationError as err:
        return FormResult(None, doc, err, field_of(err.field))


def to_text(document: Mapping[str, Any], *, header: str = "") -> str:
    """The TOML text of a document (a comment line first), as the record store keeps it.

    Parameters
    ----------
    document : mapping
    header : str
        Comment lines written first.

    Returns
    -------
    str
    """
    lines = [f"# {line}" for line in header.splitlines()]
    return "\n".join([*lines, tomli_w.dumps(dict(document))]) if lines else tomli_w.dumps(dict(document))
