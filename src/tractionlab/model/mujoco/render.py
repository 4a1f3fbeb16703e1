"""A picture of the plant with MuJoCo's offscreen renderer (needs an OpenGL: EGL or OSMesa).

MuJoCo picks its OpenGL backend from ``MUJOCO_GL`` when it is first imported; set it (``egl``,
then ``osmesa``) before anything imports ``mujoco``. ``tractionlab plant render`` tries each in a
fresh process.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import BinaryIO, cast

import numpy as np

from tractionlab.core.files import atomic_open
from tractionlab.model.mujoco.plant import MujocoPlant, PlantState, import_mujoco

__all__ = ["render_image", "save_png"]


def render_image(
    plant: MujocoPlant, state: PlantState, *, width: int = 1280, height: int = 960, camera: str = "overview"
) -> np.ndarray:
    """RGB image ``(height, width, 3)`` of the plant's full model (with its geoms) in ``state``."""
    mujoco = import_mujoco()
    model = mujoco.MjModel.from_xml_string(plant.mjcf.xml)
    data = mujoco.MjData(model)
    data.qpos[:] = state.qpos
    data.qvel[:] = state.qvel
    mujoco.mj_forward(model, data)
    with mujoco.Renderer(model, height=height, width=width) as renderer:
        renderer.update_scene(data, camera=camera)
        return renderer.render().copy()


def save_png(image: np.ndarray, path: str | os.PathLike[str]) -> Path:
    """Write an RGB image as PNG, atomically (matplotlib's writer)."""
    import matplotlib.image

    p = Path(path)
    with atomic_open(p, "wb") as fh:
        matplotlib.image.imsave(cast(BinaryIO, fh), image, format="png")
    return p
