"""``CameraRenderer``: the one way dm1 turns a MuJoCo state into camera images.

The same renderer draws the demonstrations' images (replayed from their recorded states,
:mod:`dm1.data.render_demos`) and the evaluation env's observations (:class:`~dm1.envs.RobosuiteGymEnv`),
so a policy sees at evaluation exactly the pixels it was trained on.

Quality (``RENDER_QUALITIES``): ``"fast"`` (the default) draws without shadows, reflections and
multisampling; ``"full"`` is the model's own settings (robosuite's offscreen renderer: 4x multisampling,
shadows, reflections). On Mesa's software renderer the fast frame costs about half the full one
(``benchmarks/render_cost.py``, ``docs/results.md``, "Image pipeline cost").

A frame is drawn from a state, robosuite's flattened ``[time, qpos, qvel]`` (``env.sim.get_state().flatten()``,
a demonstration's ``states``), forwarded in the renderer's own ``MjData``: the live env's simulation is
never touched, and a recorded state and the live one give the same pixels. Images are ``uint8 [H, W, 3]``
upright (row 0 is the top of the picture); ``mujoco.Renderer`` reads them that way, unlike robosuite's
camera observations.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

__all__ = ["RENDER_QUALITIES", "CameraRenderer", "mujoco_state"]

#: quality name -> (offscreen multisamples or None for the model's, shadows and reflections on)
RENDER_QUALITIES: dict[str, tuple[int | None, bool]] = {"fast": (0, False), "full": (None, True)}


def _mujoco():
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    return mujoco


class CameraRenderer:
    """Render ``cameras`` of a MuJoCo ``model`` at ``size`` x ``size`` pixels.

    Args:
        model: a ``mujoco.MjModel`` (robosuite's ``env.sim.model._model``). ``quality="fast"`` sets its
            ``vis.quality.offsamples`` to 0 (a visual setting; the physics do not read it).
        cameras: camera names of the model. ``ValueError`` naming the model's cameras for an unknown one.
        size: image side in pixels (at most the model's offscreen buffer, ``vis.global_.offwidth``).
        quality: a key of :data:`RENDER_QUALITIES`.
    """

    def __init__(self, model, cameras: Sequence[str], size: int, quality: str = "fast") -> None:
        mujoco = _mujoco()
        if quality not in RENDER_QUALITIES:
            raise ValueError(f"unknown render quality {quality!r}; valid: {sorted(RENDER_QUALITIES)}")
        names = [model.camera(i).name for i in range(model.ncam)]
        unknown = [c for c in cameras if c not in names]
        if unknown:
            raise ValueError(f"camera(s) {unknown} not in the model; its cameras: {names}")
        samples, effects = RENDER_QUALITIES[quality]
        if samples is not None:
            model.vis.quality.offsamples = samples
        self.model = model
        self._data = mujoco.MjData(model)
        self.cameras = tuple(cameras)
        self.size = size
        self.quality = quality
        self._renderer = mujoco.Renderer(model, size, size)
        for flag in (mujoco.mjtRndFlag.mjRND_SHADOW, mujoco.mjtRndFlag.mjRND_REFLECTION):
            self._renderer.scene.flags[flag] = effects

    def render(self, flat_state: np.ndarray) -> dict[str, np.ndarray]:
        """camera -> ``uint8 [size, size, 3]`` image of the model in ``flat_state`` (:func:`mujoco_state`)."""
        mujoco_state(self.model, self._data, flat_state)
        images = {}
        for camera in self.cameras:
            self._renderer.update_scene(self._data, camera=camera)
            images[camera] = self._renderer.render()
        return images

    def close(self) -> None:
        """Free the GL context."""
        self._renderer.close()


def mujoco_state(model, data, flat_state: np.ndarray) -> None:
    """Put robosuite's flattened state ``[time, qpos (nq), qvel (nv)]`` (``env.sim.get_state().flatten()``,
    the ``states`` of a demonstration) into ``data`` and run ``mj_forward``. ``ValueError`` naming the sizes
    when ``flat_state`` is not ``1 + nq + nv`` long."""
    mujoco = _mujoco()
    expected = 1 + model.nq + model.nv
    if flat_state.shape != (expected,):
        raise ValueError(
            f"state of shape {flat_state.shape}, expected ({expected},) = 1 + nq ({model.nq}) + nv ({model.nv})"
        )
    data.time = flat_state[0]
    data.qpos[:] = flat_state[1 : 1 + model.nq]
    data.qvel[:] = flat_state[1 + model.nq :]
    mujoco.mj_forward(model, data)
