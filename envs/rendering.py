"""Headless rendering shared by the simulator families (CPU software renderers or a GPU)."""
from __future__ import annotations

import os
from pathlib import Path

import numpy as np

PROJECT_ROOT = Path(__file__).resolve().parent.parent


def configure_headless() -> None:
    """Default to EGL for MuJoCo (Mesa's software EGL on CPU, the GPU's EGL where one exists).

    Must run before `mujoco` is imported; users can still choose `MUJOCO_GL=osmesa`.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    if os.environ["MUJOCO_GL"] in ("egl", "osmesa"):
        os.environ.setdefault("PYOPENGL_PLATFORM", os.environ["MUJOCO_GL"])


def vulkan_icd() -> str | None:
    """Point the Vulkan loader at the project's lavapipe (scripts/install-system.sh), if no ICD is set.

    SAPIEN (ManiSkill3) needs Vulkan even for state-only simulation; Debian 12's own lavapipe is too
    old. Returns the ICD file in use, or None when none is known.
    """
    if os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES"):
        return os.environ.get("VK_ICD_FILENAMES") or os.environ.get("VK_DRIVER_FILES")
    icd = PROJECT_ROOT / ".deps" / "mesa" / "lvp_icd.json"
    if icd.exists():
        os.environ["VK_ICD_FILENAMES"] = str(icd)
        return str(icd)
    return None


class MujocoCameraRenderer:
    """Offscreen frames from named cameras of a MuJoCo model, shadows off unless asked.

    One GL context per instance; `close()` frees it (an env that is closed holds no renderer).
    """

    def __init__(self, model, data, size: int, shadows: bool = False, flip_cameras: tuple[str, ...] = ()):
        import mujoco

        self._mujoco = mujoco
        self.model = model
        self.data = data
        self._renderer = mujoco.Renderer(model, height=size, width=size)
        self._renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
        self._flip = set(flip_cameras)
        self._ids: dict[str, int] = {}

    def camera_id(self, camera: str) -> int:
        if camera not in self._ids:
            cam_id = self._mujoco.mj_name2id(self.model, self._mujoco.mjtObj.mjOBJ_CAMERA, camera)
            if cam_id < 0:
                raise ValueError(f"MuJoCo model has no camera {camera!r}")
            self._ids[camera] = cam_id
        return self._ids[camera]

    def render(self, camera: str) -> np.ndarray:
        r = self._renderer
        r.update_scene(self.data, camera=self.camera_id(camera))
        frame = r.render()
        if camera in self._flip:
            frame = frame[::-1]
        return np.ascontiguousarray(frame, dtype=np.uint8)

    @property
    def open(self) -> bool:
        return self._renderer is not None

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
