"""``tractionlab plant``: the MuJoCo plant's model file and a picture of it (issue 12).

* ``tractionlab plant export [--out FILE] [--config FILE] [--alpha-deg A]`` writes the generated
  MJCF (or prints it), to open in MuJoCo's viewer (``python -m mujoco.viewer --mjcf FILE``).
* ``tractionlab plant render [--out PNG] [--config FILE] [--alpha-deg A] [--gamma-deg G]`` renders
  the robot and the leg with MuJoCo's offscreen renderer (EGL, else OSMesa, each tried in a fresh
  process; exit 1 with a message when neither works).

``--config`` names a TOML file whose ``[plant]`` table (read strictly), and ``[robot]`` and
``[patient]`` tables if present, build the plant; its other tables are left to their own readers,
so a scenario or a prescription can be given. Without it: the paper's robot and the defaults.
"""

from __future__ import annotations

import argparse
import math
import os
import subprocess
import sys
import warnings
from pathlib import Path
from typing import Any

from tractionlab.core import validation as v
from tractionlab.core.files import read_toml, write_text_atomic
from tractionlab.core.validation import ValidationError

__all__ = ["add_command"]

#: OpenGL backends tried for a picture, in order (MuJoCo's MUJOCO_GL values).
GL_BACKENDS = ("egl", "osmesa")


def _patient(data: Any) -> Any:
    from tractionlab.model.patient import Patient

    known = ("body_mass", "height", "sex", "age")
    if not isinstance(data, dict):
        raise ValidationError("patient", data, f"a table with the keys {list(known)}")
    for key in data:
        if key not in known:
            raise ValidationError(f"patient.{key}", data[key], f"one of the keys {list(known)}")
    return Patient(**data)


def _build(args: argparse.Namespace) -> tuple[Any, float, Any, Any]:
    """Robot, alpha, parameters and patient from the options."""
    from tractionlab.model.mujoco.params import PlantParameters
    from tractionlab.model.robot import AnthropometryWarning, Robot

    data = read_toml(args.config) if args.config is not None else {}
    params = PlantParameters.from_dict(data["plant"]) if "plant" in data else PlantParameters()
    patient = _patient(data["patient"]) if "patient" in data else None
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", AnthropometryWarning)
        if "robot" in data:
            robot = Robot.from_dict(data["robot"])
        else:
            robot = patient.robot() if patient is not None else Robot.paper()
    alpha = math.radians(v.real("--alpha-deg", args.alpha_deg))
    if not robot.alpha_limits[0] <= alpha <= robot.alpha_limits[1]:
        raise ValidationError("--alpha-deg", args.alpha_deg, "an extension inside the robot's alpha_limits")
    return robot, alpha, params, patient


def _cmd_export(args: argparse.Namespace) -> int:
    from tractionlab.model.mujoco.mjcf import build_mjcf

    robot, alpha, params, patient = _build(args)
    xml = build_mjcf(robot, alpha, params, patient).xml
    if args.out is None:
        sys.stdout.write(xml)
    else:
        write_text_atomic(Path(args.out), xml)
        print(f"wrote {args.out} (MJCF; open it with: python -m mujoco.viewer --mjcf {args.out})")
    return 0


def _render_here(args: argparse.Namespace) -> int:
    """Render in this process (MUJOCO_GL already set)."""
    from tractionlab.model.mujoco.plant import MujocoPlant
    from tractionlab.model.mujoco.render import render_image, save_png

    robot, alpha, params, patient = _build(args)
    plant = MujocoPlant(robot, alpha, params, patient=patient)
    gamma = math.radians(v.real("--gamma-deg", args.gamma_deg))
    state = plant.init_state(gamma, 0.0)
    save_png(render_image(plant, state, width=args.width, height=args.height), args.out)
    print(f"wrote {args.out} ({args.width} x {args.height}, MUJOCO_GL={os.environ.get('MUJOCO_GL', '')})")
    return 0


def _cmd_render(args: argparse.Namespace) -> int:
    if args.here:
        return _render_here(args)
    errors = []
    for backend in GL_BACKENDS:
        cmd = [sys.executable, "-m", "tractionlab.app.cli", *_argv(args), "--here"]
        run = subprocess.run(cmd, env={**os.environ, "MUJOCO_GL": backend}, capture_output=True, text=True)
        if run.returncode == 0:
            sys.stdout.write(run.stdout)
            return 0
        errors.append(f"{backend}: {(run.stderr.strip().splitlines() or ['failed'])[-1]}")
    why = "; ".join(errors)
    print(f"tractionlab plant render: no OpenGL for MuJoCo's offscreen renderer ({why})", file=sys.stderr)
    return 1


def _argv(args: argparse.Namespace) -> list[str]:
    """The render command's own arguments, rebuilt from the parsed options."""
    out = ["plant", "render", "--out", str(args.out), "--alpha-deg", str(args.alpha_deg)]
    out += ["--gamma-deg", str(args.gamma_deg), "--width", str(args.width), "--height", str(args.height)]
    return out + (["--config", str(args.config)] if args.config is not None else [])


def add_command(subparsers: Any) -> None:
    """Add ``tractionlab plant export`` and ``tractionlab plant render`` to the CLI's subparsers."""
    plant = subparsers.add_parser(
        "plant",
        help="the MuJoCo plant: write its MJCF model, render a picture of it",
        description="The high-fidelity plant of issue 12 (pip install 'tractionlab[mujoco]' to simulate or render).",
    )
    actions = plant.add_subparsers(dest="plant_command", required=True, metavar="ACTION")

    def common(cmd: argparse.ArgumentParser) -> None:
        what = "TOML file with a [plant] table (and [robot], [patient]); default: the paper's robot"
        cmd.add_argument("--config", default=None, metavar="FILE", help=what)
        cmd.add_argument("--alpha-deg", type=float, default=30.0, help="extension (frame tilt), deg (default 30)")

    export = actions.add_parser(
        "export",
        help="write the generated MJCF (default: print it)",
        description="The plant's MuJoCo model as MJCF text: frame, leg, cables, winches.",
    )
    export.add_argument("--out", default=None, metavar="FILE", help="file to write (default: print)")
    common(export)
    export.set_defaults(run=_cmd_export)
    render = actions.add_parser(
        "render",
        help="render the robot and the leg to a PNG (MuJoCo's offscreen renderer)",
        description="A picture of the plant at rest at --gamma-deg, holding its leg (EGL, else OSMesa).",
    )
    render.add_argument(
        "--out", default="mujoco_plant.png", metavar="PNG", help="image file (default mujoco_plant.png)"
    )
    render.add_argument("--gamma-deg", type=float, default=10.0, help="side bending shown, deg (default 10)")
    render.add_argument("--width", type=int, default=1280)
    render.add_argument("--height", type=int, default=960)
    render.add_argument("--here", action="store_true", help=argparse.SUPPRESS)
    common(render)
    render.set_defaults(run=_cmd_render)
