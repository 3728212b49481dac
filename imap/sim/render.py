"""Process-wide SAPIEN rendering set-up: one clear error when no Vulkan device exists, and a
keep-alive scene so that shader pipelines are compiled once per process.

SAPIEN frees its compiled pipelines when the last scene of a process dies, so a later scene would
pay the compilation again. :func:`ensure_renderer` keeps one tiny scene with an ``imap``-shader
camera alive for the life of the process (~0.9 s to warm on lavapipe). SAPIEN's ``default`` pack
is warmed on its first use: it samples a BRDF lookup table that svulkan2 computes on the first
picture of a process (~9 s on lavapipe), which the ``imap`` pack does without.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

# Camera shader packs: "imap" is our one-pass Lambert shader (imap/sim/shaders/imap, about twice
# as fast on lavapipe as SAPIEN's three-pass PBR "default" at 80x80, same Position/Segmentation).
SHADERS = {"imap": str(Path(__file__).with_name("shaders") / "imap"), "default": ""}

_LOCK = threading.Lock()
_KEEPALIVE: dict = {}

NO_VULKAN_HELP = (
    "SAPIEN found no Vulkan rendering device. imap renders on the CPU through Mesa's lavapipe, "
    "which must be version 24.3 or newer (it needs VK_KHR_external_semaphore_fd). "
    "On Debian 13: `apt-get install mesa-vulkan-drivers libvulkan1`. On Debian 12 (Mesa 22.3 is too old): "
    "add the bookworm-backports suite and `apt-get install -t bookworm-backports mesa-vulkan-drivers`. "
    "On a machine with a GPU, install its Vulkan driver instead. `bash scripts/bootstrap.sh` does this for you."
)


class RenderDeviceError(RuntimeError):
    """Raised when SAPIEN cannot find a Vulkan device to render with."""


def _is_device_error(err: BaseException) -> bool:
    msg = str(err).lower()
    return "rendering device" in msg or "vulkan" in msg or "vk_" in msg


def ensure_renderer() -> None:
    """Initialise SAPIEN's renderer once per process and warm up its pipelines.

    Raises:
        RenderDeviceError: with install instructions when no Vulkan device is available.
    """
    if _KEEPALIVE:
        return
    with _LOCK:
        if _KEEPALIVE:
            return
        import sapien

        try:
            scene = sapien.Scene()
            cams = [add_camera(scene, "keepalive_imap", 16, 16, 90.0, 0.05, 10.0, "imap")]
            builder = scene.create_actor_builder()
            builder.add_box_visual(half_size=[0.1, 0.1, 0.1])
            builder.build_static(name="keepalive_box").set_pose(sapien.Pose([1.0, 0.0, 0.0]))
            scene.update_render()
            for cam in cams:
                cam.take_picture()
                for name in ("Color", "Position", "Segmentation"):
                    cam.get_picture(name)
        except RuntimeError as err:
            if _is_device_error(err):
                raise RenderDeviceError(NO_VULKAN_HELP) from None
            raise
        _KEEPALIVE["scene"] = scene
        _KEEPALIVE["cameras"] = cams


def add_camera(scene, name: str, width: int, height: int, fovy_deg: float, near: float, far: float,
               shader: str = "imap"):
    """A camera on its own entity in ``scene``, rendering with the shader pack ``shader``."""
    import sapien

    if shader not in SHADERS:
        raise ValueError(f"unknown camera shader {shader!r}; valid: {', '.join(SHADERS)}")
    camera = sapien.render.RenderCameraComponent(width, height, SHADERS[shader])
    camera.set_fovy(np.deg2rad(fovy_deg), compute_x=True)
    camera.near, camera.far = near, far
    camera.name = name
    mount = sapien.Entity()
    mount.name = name
    mount.add_component(camera)
    scene.add_entity(mount)
    return camera


def new_scene(timestep: float = 1.0 / 60.0):
    """A new ``sapien.Scene`` with the renderer initialised (see :func:`ensure_renderer`)."""
    import sapien

    ensure_renderer()
    # Enhanced determinism: a step depends only on the current state, not on contact caches left
    # by earlier episodes, so the same seed and actions reproduce the same world after a reset.
    sapien.physx.set_scene_config(enable_enhanced_determinism=True, enable_pcm=False)
    scene = sapien.Scene()
    scene.set_timestep(timestep)
    return scene
