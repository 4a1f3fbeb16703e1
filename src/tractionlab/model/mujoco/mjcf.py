"""MJCF generation: the robot, the leg and the winches as a MuJoCo model (plain XML text).

Frames are the paper's (NOTES.md): the ``frame`` body is the holder frame, rotated by ``alpha``
about the world x axis (extension, fixed during a trial); in it the leg lies along +y from the
hip at the origin, the hip's hinge turns it about z (side bending ``gamma``) and, with the spine
enabled, a slide along the leg's own axis carries the traction (the spine's Kelvin-Voigt
element as the slide's stiffness and damping). Gravity is world -z.

The leg (:class:`LegSegments`):

* ``rigid``: one body with the robot's :class:`~tractionlab.Leg` (mass, centre of mass on the
  axis, inertia ``I`` about the hip's z axis).
* ``segments``: thigh, shank and foot of both legs combined (masses and inertias doubled, the
  legs' lateral offset neglected as in :class:`~tractionlab.Patient`), from de Leva (1996). The
  knee has two hinges (flexion about x, varus-valgus about z) and the ankle one (about x), each
  with the brace's stiffness and damping; the foot's centre of mass is at the ankle, as in
  :attr:`Patient.leg`. With very stiff joints the chain is the patient's rigid leg.

Each cable is a spatial tendon from its anchor ``A_i`` to the brace site. With a winch that has
inertia, the tendon starts at a *drum slider*: a slide joint below the anchor pulley whose
coordinate ``q_i`` is the cable reeled in (m; the drum angle is ``q_i / r``), with the winch's
reflected inertia as armature, its viscous friction, its dry friction (a clipped linear damper,
:attr:`WinchParameters.friction_velocity`) and the motor's pull as joint actuators; its range
ends 5 cm short of the pulley (the cable's end on the drum: the drum cannot pay out more, which
keeps an unstable run physical). The hip has an end stop 30 deg beyond the range of motion. The
tendon's length is then ``D0 + q_i + |A_i B|`` and its spring has the dead band ``[0, L_rest]``:
elastic above the rest length, slack (exactly no force) below it. The cable's material damping
is not MuJoCo's tendon damping (which acts on a slack tendon too and would push a slackening
cable): it is a tendon actuator whose force ``-c L_dot`` is clamped to pulling only (it acts
while the cable lengthens: the loading branch of a rope's hysteresis loop) and is switched on by
the plant only for a cable that is taut at the start of the sample. With an ideal winch the tendon runs from the
anchor and its actuator is the tension source.

Nothing here imports MuJoCo: the text can be written out (``tractionlab plant export``) and
inspected in MuJoCo's viewer.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import Any

import numpy as np

from tractionlab.core.validation import ValidationError
from tractionlab.model.dynamics import Disturbance
from tractionlab.model.mujoco.params import LegModel, PlantParameters
from tractionlab.model.patient import SEGMENTS, Patient, Segment
from tractionlab.model.robot import Robot

__all__ = ["LegSegments", "MjcfModel", "Segment3", "build_mjcf", "leg_segments", "without_visuals"]

#: Extra length of the virtual drum slider beyond the largest payout, m (see :func:`build_mjcf`).
_SLIDER_MARGIN = 0.1
#: The hip's end stop beyond the robot's range of motion (the body's own limit), rad.
_HIP_STOP = math.radians(30.0)


@dataclass(frozen=True)
class Segment3:
    """One body of the leg chain (both legs combined).

    Attributes
    ----------
    name : str
        ``"thigh"``, ``"shank"`` or ``"foot"``.
    mass : float
        kg.
    length : float
        Proximal joint to distal joint (the foot: heel to toe), m.
    com : float
        Centre of mass from the proximal joint along the leg's axis, m.
    inertia : tuple of 3 floats
        Principal moments about the centre of mass along the body's x, y, z axes, kg m^2.
    """

    name: str
    mass: float
    length: float
    com: float
    inertia: tuple[float, float, float]


@dataclass(frozen=True)
class LegSegments:
    """The leg chain: thigh, shank, foot (the foot's centre of mass at the ankle)."""

    thigh: Segment3
    shank: Segment3
    foot: Segment3

    @property
    def mass(self) -> float:
        """Total mass, kg."""
        return self.thigh.mass + self.shank.mass + self.foot.mass

    @property
    def length(self) -> float:
        """Hip to ankle, m."""
        return self.thigh.length + self.shank.length

    @property
    def inertia(self) -> float:
        """Inertia about the hip's z axis with the joints straight, kg m^2."""
        total = 0.0
        for seg, base in ((self.thigh, 0.0), (self.shank, self.thigh.length), (self.foot, self.length)):
            d = base + seg.com
            total += seg.inertia[2] + seg.mass * d * d
        return total


def leg_segments(robot: Robot, patient: Patient | None = None, sex: str = "male") -> LegSegments:
    """The leg chain of a patient, or de Leva's proportions scaled to ``robot.leg``.

    With a patient: each segment as :attr:`Patient.leg` computes it (twice, for both legs). Without:
    de Leva's mass fractions scaled to ``robot.leg.mass`` and segment lengths to ``robot.leg.length``
    (the paper's 14 kg, 0.9 m leg then gets a thigh-heavy chain whose inertia about the hip is well
    below the slender rod's ``m L^2 / 3``: that difference is part of what the chain models).
    """
    table = SEGMENTS[patient.sex if patient is not None else sex]
    parts: dict[str, Segment] = {}
    for name in ("thigh", "shank", "foot"):
        seg = table[name]
        assert isinstance(seg, Segment)
        parts[name] = seg
    stature = table["stature"]
    assert isinstance(stature, float)
    if patient is not None:
        scale = patient.height / stature
        mass_of = {n: 2.0 * s.mass_fraction * patient.body_mass for n, s in parts.items()}
    else:
        scale = robot.leg.length / (parts["thigh"].length + parts["shank"].length)
        total = sum(s.mass_fraction for s in parts.values())
        mass_of = {n: robot.leg.mass * s.mass_fraction / total for n, s in parts.items()}
    out = {}
    for name, seg in parts.items():
        length = seg.length * scale
        m = mass_of[name]
        rx, ry, rz = seg.flexion_radius_fraction, seg.axial_radius_fraction, seg.radius_fraction
        inertia = (m * (rx * length) ** 2, m * (ry * length) ** 2, m * (rz * length) ** 2)
        com = 0.0 if name == "foot" else seg.com_fraction * length
        out[name] = Segment3(name=name, mass=m, length=length, com=com, inertia=inertia)
    return LegSegments(**out)


@dataclass(frozen=True)
class MjcfModel:
    """Generated MJCF text and the numbers the plant needs to read its state.

    Attributes
    ----------
    xml : str
        The MJCF document.
    rest_lengths : tuple of 2 floats
        Each cable tendon's rest length ``L_rest`` (drum slider included), m; 0 with ideal winches.
    slider_offset : float
        ``D0``: the drum slider's distance below the anchor pulley at ``q = 0``, m.
    free_offset : float
        Free cable from drum to pulley (:attr:`CableParameters.drum_span`), m.
    winch : bool
        True when the winches have inertia (drum sliders exist).
    segments : LegSegments or None
        The chain (None for a rigid leg).
    brace_body : str
        The body that carries the brace site.
    """

    xml: str
    rest_lengths: tuple[float, float]
    slider_offset: float
    free_offset: float
    winch: bool
    segments: LegSegments | None
    brace_body: str


def without_visuals(xml: str) -> str:
    """The same model without geoms, lights, cameras and visual settings (they carry no mass here).

    The plant simulates this lean text: every geom of the generated model is a picture only (the
    inertias are explicit and contacts are off), and MuJoCo's kinematics would place each of them
    at every integration stage.
    """
    root = ET.fromstring(xml)
    for parent in root.iter():
        for child in list(parent):
            if child.tag in ("geom", "light", "camera", "asset", "visual"):
                parent.remove(child)
    return ET.tostring(root, encoding="unicode")


def _vec(x: Any) -> str:
    return " ".join(f"{float(c):.17g}" for c in np.ravel(x))


def _inertial(mass: float, com_y: float, inertia: tuple[float, float, float]) -> str:
    return f'<inertial pos="0 {com_y:.17g} 0" mass="{mass:.17g}" diaginertia="{_vec(inertia)}"/>'


def _hip_joints(robot: Robot, params: PlantParameters, disturbance: Disturbance | None) -> str:
    viscous = 0.0 if disturbance is None else disturbance.viscous
    stop = min(max(abs(robot.gamma_limits[0]), abs(robot.gamma_limits[1])) + _HIP_STOP, 0.5 * math.pi)
    out = f'<joint name="hip" type="hinge" axis="0 0 1" damping="{viscous:.17g}" range="{-stop:.17g} {stop:.17g}"/>'
    if params.spine.enabled:
        s = params.spine
        out += (
            f'\n        <joint name="spine" type="slide" axis="0 1 0" stiffness="{s.stiffness:.17g}" '
            f'damping="{s.damping:.17g}" springref="0"/>'
        )
    return out


def _leg_capsules(y0: float, y1: float, radius: float, rgba: str) -> str:
    """Two visual capsules (left and right leg) from y0 to y1 on the body's axis."""
    return "\n".join(
        f'<geom type="capsule" fromto="{x:.3g} {y0:.6g} 0 {x:.3g} {y1:.6g} 0" size="{radius:.3g}" rgba="{rgba}"/>'
        for x in (-0.09, 0.09)
    )


def _brace_site(y: float) -> str:
    return (
        f'<site name="brace" pos="0 {y:.17g} 0" size="0.02" rgba="0.9 0.5 0.1 1"/>'
        f'<geom type="box" pos="0 {y:.17g} 0" size="0.16 0.03 0.05" rgba="0.25 0.25 0.3 1"/>'
    )


def _rigid_leg(robot: Robot, params: PlantParameters, dist: Disturbance | None) -> tuple[str, str]:
    leg = robot.leg
    d = leg.com_distance
    about_com = leg.inertia - leg.mass * d * d
    axial = leg.mass * (0.07 * leg.length) ** 2
    body = f"""
      <body name="leg">
        {_hip_joints(robot, params, dist)}
        {_inertial(leg.mass, d, (about_com, axial, about_com))}
        {_leg_capsules(0.0, leg.length, 0.06, "0.85 0.7 0.6 1")}
        {_brace_site(float(robot.B0[1]))}
      </body>"""
    return body, "leg"


def _chain_leg(robot: Robot, params: PlantParameters, seg: LegSegments, dist: Disturbance | None) -> tuple[str, str]:
    lp = params.leg
    y_b = float(robot.B0[1])
    lt, ls = seg.thigh.length, seg.shank.length
    where = "thigh" if y_b <= lt else ("shank" if y_b <= lt + ls + 1e-9 else "foot")
    local = {"thigh": y_b, "shank": y_b - lt, "foot": y_b - lt - ls}[where]
    site = {n: (_brace_site(local) if n == where else "") for n in ("thigh", "shank", "foot")}
    knee = f'stiffness="{lp.knee_stiffness:.17g}" damping="{lp.knee_damping:.17g}" springref="0"'
    ankle = f'stiffness="{lp.ankle_stiffness:.17g}" damping="{lp.ankle_damping:.17g}" springref="0"'
    foot_len = seg.foot.length
    body = f"""
      <body name="thigh">
        {_hip_joints(robot, params, dist)}
        {_inertial(seg.thigh.mass, seg.thigh.com, seg.thigh.inertia)}
        {_leg_capsules(0.0, lt, 0.075, "0.85 0.7 0.6 1")}
        {site["thigh"]}
        <body name="shank" pos="0 {lt:.17g} 0">
          <joint name="knee_flexion" type="hinge" axis="1 0 0" {knee}/>
          <joint name="knee_varus" type="hinge" axis="0 0 1" {knee}/>
          {_inertial(seg.shank.mass, seg.shank.com, seg.shank.inertia)}
          {_leg_capsules(0.0, ls, 0.05, "0.85 0.7 0.6 1")}
          {site["shank"]}
          <body name="foot" pos="0 {ls:.17g} 0">
            <joint name="ankle" type="hinge" axis="1 0 0" {ankle}/>
            {_inertial(seg.foot.mass, 0.0, seg.foot.inertia)}
            <geom type="box" pos="-0.09 0.04 {0.4 * foot_len:.6g}" size="0.04 0.03 {0.5 * foot_len:.6g}"
                  rgba="0.8 0.65 0.55 1"/>
            <geom type="box" pos="0.09 0.04 {0.4 * foot_len:.6g}" size="0.04 0.03 {0.5 * foot_len:.6g}"
                  rgba="0.8 0.65 0.55 1"/>
            {site["foot"]}
          </body>
        </body>
      </body>"""
    return body, where


def _winch_xml(i: int, anchor: np.ndarray, params: PlantParameters, d0: float) -> str:
    """Drum visuals on the frame and, for a winch with inertia, the drum slider body."""
    a = anchor
    drum = a + np.array([0.0, 0.0, -d0])
    out = (
        f'<site name="anchor_{i}" pos="{_vec(a)}" size="0.015" rgba="0.2 0.2 0.2 1"/>\n'
        f'      <geom type="cylinder" pos="{_vec(a)}" size="0.04 0.012" euler="0 1.5708 0" rgba="0.6 0.6 0.65 1"/>\n'
        f'      <geom type="cylinder" pos="{_vec(drum)}" size="0.05 0.05" euler="0 1.5708 0" rgba="0.3 0.35 0.45 1"/>\n'
        f'      <geom type="box" pos="{_vec(drum + np.array([0.09, 0.0, 0.0]))}" size="0.04 0.05 0.05" '
        f'rgba="0.15 0.15 0.2 1"/>'
    )
    if params.winch.ideal:
        return out
    w = params.winch
    m_eq = w.reflected_inertia / w.drum_radius**2
    return (
        out
        + f"""
      <body name="drum_{i}" pos="{_vec(drum)}" gravcomp="1">
        <joint name="drum_{i}" type="slide" axis="0 0 -1" armature="{m_eq:.17g}"
               damping="{w.viscous_friction / w.drum_radius**2:.17g}"
               range="{-(d0 - 0.5 * _SLIDER_MARGIN):.17g} {d0:.17g}"/>
        <inertial pos="0 0 0" mass="1e-6" diaginertia="1e-9 1e-9 1e-9"/>
        <site name="drum_{i}" size="0.005"/>
      </body>"""
    )


def _tendons(winch: bool, rest: tuple[float, float], k0: tuple[float, float]) -> str:
    out = []
    for i in (1, 2):
        if winch:
            spring = f'stiffness="{k0[i - 1]:.17g}" springlength="0 {rest[i - 1]:.17g}"'
            path = f'<site site="drum_{i}"/><site site="anchor_{i}"/><site site="brace"/>'
        else:
            spring, path = "", f'<site site="anchor_{i}"/><site site="brace"/>'
        out.append(f'<spatial name="cable_{i}" width="0.004" rgba="0.95 0.85 0.2 1" {spring}>{path}</spatial>')
    return "\n    ".join(out)


def _dry_friction(name: str, joint: str, force: float, velocity: float) -> str:
    """Dry friction ``-force clip(v / velocity, -1, 1)`` on a joint: a clipped linear damper (no constraint)."""
    return (
        f'<general name="{name}" joint="{joint}" gainprm="0" biastype="affine" '
        f'biasprm="0 0 {-force / velocity:.17g}" forcelimited="true" forcerange="{-force:.17g} {force:.17g}"/>'
    )


def _actuators(params: PlantParameters, damping: tuple[float, float], disturbance: Disturbance | None) -> str:
    """The actuators (``ctrl`` in brackets).

    Ideal winch: the tension source on each tendon (tension, N). Winch with inertia: the cable's
    pull-only damper on each tendon (1 while taut, 0 while slack; its force ``-c L_dot ctrl`` is
    clamped to ``<= 0``: it pulls while the cable lengthens and never pushes), the motor's pull on
    each drum slider (pull, N) and the drum's dry friction. The hip's dry friction of a disturbance.
    """
    out = []
    if params.winch.ideal:
        out += [f'<motor name="cable_{i}" tendon="cable_{i}" gear="-1"/>' for i in (1, 2)]
    else:
        w = params.winch
        out += [
            f'<general name="cable_{i}" tendon="cable_{i}" gaintype="affine" gainprm="0 0 {-damping[i - 1]:.17g}" '
            'biastype="none" ctrllimited="true" ctrlrange="0 1" forcelimited="true" forcerange="-1e12 0"/>'
            for i in (1, 2)
        ]
        out += [f'<motor name="winch_{i}" joint="drum_{i}" gear="1"/>' for i in (1, 2)]
        if w.coulomb_friction > 0.0:
            force, speed = w.coulomb_friction / w.drum_radius, w.friction_velocity * w.drum_radius
            out += [_dry_friction(f"drum_friction_{i}", f"drum_{i}", force, speed) for i in (1, 2)]
    if disturbance is not None and disturbance.coulomb > 0.0:
        out.append(_dry_friction("hip_friction", "hip", disturbance.coulomb, disturbance.coulomb_velocity))
    return "\n    ".join(out)


def slider_offset(robot: Robot) -> float:
    """``D0``: longer than any payout over the range of motion, so the slider never passes the pulley."""
    g = np.linspace(robot.gamma_limits[0], robot.gamma_limits[1], 201)
    lengths = robot.cable_lengths(g)
    return float(np.max(lengths.max(axis=0) - lengths.min(axis=0))) + _SLIDER_MARGIN


def build_mjcf(
    robot: Robot,
    alpha: float,
    parameters: PlantParameters,
    patient: Patient | None = None,
    disturbance: Disturbance | None = None,
) -> MjcfModel:
    """The MJCF of the plant: frame tilted by ``alpha``, leg, cables and winches (module docstring).

    At ``gamma = 0`` with the drum sliders at ``q = 0`` each cable is exactly at its rest length;
    the plant's initial state reels the drums in until the cables carry the initial tensions. A
    ``disturbance`` puts its viscous part and its Coulomb friction (clipped-linear instead of tanh,
    with the same velocity scale) on the hip; the plant applies its bias and periodic torque.
    """
    if not isinstance(robot, Robot):
        raise ValidationError("robot", robot, "a tractionlab.Robot")
    if not isinstance(parameters, PlantParameters):
        raise ValidationError("parameters", parameters, "a PlantParameters")
    if patient is not None and not isinstance(patient, Patient):
        raise ValidationError("patient", patient, "a tractionlab.Patient or None")
    if disturbance is not None and not isinstance(disturbance, Disturbance):
        raise ValidationError("disturbance", disturbance, "a tractionlab.Disturbance or None")
    winch = not parameters.winch.ideal
    d0 = slider_offset(robot)
    l0 = robot.cable_lengths(0.0)
    rest = (d0 + float(l0[0]), d0 + float(l0[1])) if winch else (0.0, 0.0)
    ea, span = parameters.cable.axial_stiffness, parameters.cable.drum_span
    k0 = (ea / (span + float(l0[0])), ea / (span + float(l0[1])))
    damping = (parameters.cable.damping_time * k0[0], parameters.cable.damping_time * k0[1])
    if parameters.leg.model == LegModel.RIGID:
        segments = None
        leg_xml, brace_body = _rigid_leg(robot, parameters, disturbance)
    else:
        segments = leg_segments(robot, patient, parameters.leg.sex)
        leg_xml, brace_body = _chain_leg(robot, parameters, segments, disturbance)
    winches = "\n      ".join(_winch_xml(i + 1, robot.anchors[i], parameters, d0) for i in (0, 1))
    xml = _document(
        robot,
        alpha,
        parameters,
        leg_xml,
        winches,
        _tendons(winch, rest, k0),
        _actuators(parameters, damping, disturbance),
    )
    return MjcfModel(
        xml=xml,
        rest_lengths=rest,
        slider_offset=d0,
        free_offset=span,
        winch=winch,
        segments=segments,
        brace_body=brace_body,
    )


def _document(
    robot: Robot, alpha: float, params: PlantParameters, leg: str, winches: str, tendons: str, actuators: str
) -> str:
    integrator = {"rk4": "RK4", "implicitfast": "implicitfast"}[str(params.integrator)]
    reach = float(max(robot.anchors[:, 1].max(), robot.B0[1])) + 0.2
    return f"""<mujoco model="tractionlab plant">
  <!-- Generated by tractionlab (tractionlab.model.mujoco.mjcf): SI units, radians.
       Frame tilted by alpha = {math.degrees(alpha):.6g} deg; see the module docstring for the model. -->
  <compiler angle="radian" autolimits="true"/>
  <option timestep="{params.timestep:.17g}" integrator="{integrator}" gravity="0 0 {-robot.gravity:.17g}">
    <flag contact="disable"/>
  </option>
  <visual>
    <global offwidth="1280" offheight="960"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.5 0.5 0.5"/>
  </visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.92 0.92 0.9" rgb2="0.85 0.85 0.83" width="256"
             height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8"/>
    <texture type="skybox" builtin="gradient" rgb1="0.95 0.96 0.98" rgb2="0.65 0.72 0.8" width="256" height="256"/>
  </asset>
  <worldbody>
    <light pos="0.5 0.2 3" dir="-0.2 0 -1" diffuse="0.7 0.7 0.7"/>
    <camera name="overview" mode="targetbodycom" target="frame" pos="2.1 -1.5 1.8"/>
    <geom name="floor" type="plane" pos="0 0 -0.75" size="4 4 0.1" material="grid"/>
    <geom name="bed" type="box" pos="0 -0.55 -0.12" size="0.45 0.75 0.08" rgba="0.55 0.65 0.75 1"/>
    <geom name="torso" type="capsule" fromto="0 -0.15 0.06 0 -1.05 0.06" size="0.17" rgba="0.85 0.7 0.6 1"/>
    <geom name="head" type="sphere" pos="0 -1.25 0.08" size="0.11" rgba="0.85 0.7 0.6 1"/>
    <body name="frame" euler="{alpha:.17g} 0 0">
      <geom name="holder" type="box" pos="0 {0.5 * reach:.6g} -0.1" size="0.75 {0.5 * reach:.6g} 0.015"
            rgba="0.7 0.72 0.75 0.6"/>
      {winches}
      {leg}
    </body>
  </worldbody>
  <tendon>
    {tendons}
  </tendon>
  <actuator>
    {actuators}
  </actuator>
</mujoco>
"""
