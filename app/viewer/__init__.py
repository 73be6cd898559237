"""The viewer: headless (EGL) and windowed (glfw) rendering of the avatar, its tool and the HUD."""

from .camera import OrbitCamera, project
from .gl import load_png, save_png
from .renderer import SceneRenderer
from .scene import SceneFrame

__all__ = ["OrbitCamera", "SceneFrame", "SceneRenderer", "load_png", "save_png", "project"]
