"""The viewer: headless (EGL) and windowed (glfw) rendering of the avatar, its tool and the HUD."""

from .camera import OrbitCamera, project
from .renderer import SceneFrame, SceneRenderer, load_png, save_png

__all__ = ["OrbitCamera", "SceneFrame", "SceneRenderer", "load_png", "save_png", "project"]
