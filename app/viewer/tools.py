"""Tool models (hammer, drill, rag, bat, broom, spade, axe) in their tool frames, and how a hand grasps each.

Tool frames are the profiles' (core/motions.py): origin at the handle butt or grip, +x along the
handle toward the working end, +z the tool's up. Each model is one merged mesh with vertex colours;
`GRASPS` says, per tool kind and hand, the cylinder the fingers close around (or a flat palm).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from toolpuppet.core.rotations import axis_rotation

from .geometry import Mesh, cloth, lathe, rounded_box, rounded_profile

WOOD = "#b98150"
LIGHT_WOOD = "#dcb57e"
STEEL = "#a7b0ba"
DARK = "#262626"
RUBBER = "#9c2a20"


def _rot_y(deg: float) -> np.ndarray:
    return axis_rotation(np.array([0.0, 1.0, 0.0]), np.radians(deg))


def hammer() -> Mesh:
    xs = np.array([0.0, 0.002, 0.01, 0.02, 0.10, 0.20, 0.27, 0.305, 0.33, 0.332])
    rs = np.array([0.0, 0.012, 0.0145, 0.0135, 0.0125, 0.0115, 0.0105, 0.0105, 0.009, 0.0])
    handle = lathe(xs, rs, 20).transformed(color=WOOD)
    gx, gr = rounded_profile(0.006, 0.135, 0.0158, 0.004)
    grip = lathe(gx, gr, 20).transformed(color=RUBBER)
    fx, fr = rounded_profile(-0.030, 0.004, 0.0165, 0.003)
    face = lathe(fx, fr, 20, axis="z").transformed(trans=(0.30, 0, 0), color=STEEL)
    body = rounded_box((0.017, 0.0135, 0.022), 5.0).transformed(trans=(0.30, 0, 0.014), color=STEEL)
    cx = np.linspace(0.0, 0.065, 8)
    cr = np.array([0.013, 0.0125, 0.012, 0.011, 0.0095, 0.0075, 0.005, 0.0])
    claw = lathe(cx, cr, 16, axis="z").transformed(rot=_rot_y(-32.0), trans=(0.302, 0, 0.028),
                                                  scale=(1.0, 0.75, 1.0), color=STEEL)
    return Mesh.merge([handle, grip, face, body, claw])


def drill() -> Mesh:
    yellow, black = "#f0ae1c", "#2a2a2a"
    bx, br = rounded_profile(-0.075, 0.125, 0.036, 0.02)
    body = lathe(bx, br, 24).transformed(trans=(0, 0, 0.09), color=yellow)
    nose = lathe(*rounded_profile(0.115, 0.145, 0.026, 0.006), 20).transformed(trans=(0, 0, 0.09), color=black)
    cx = np.array([0.14, 0.142, 0.16, 0.185, 0.19, 0.192])
    cr = np.array([0.0, 0.021, 0.02, 0.015, 0.013, 0.0])
    chuck = lathe(cx, cr, 20).transformed(trans=(0, 0, 0.09), color="#3a3a3a")
    bit = lathe([0.19, 0.191, 0.25, 0.26, 0.261], [0.0, 0.004, 0.004, 0.0015, 0.0], 10).transformed(
        trans=(0, 0, 0.09), color=STEEL)
    grip = rounded_box((0.02, 0.0165, 0.07), 4.0).transformed(rot=_rot_y(12.0), trans=(-0.004, 0, -0.005), color=black)
    battery = rounded_box((0.05, 0.036, 0.022), 5.0).transformed(trans=(-0.01, 0, -0.088), color=black)
    trigger = rounded_box((0.008, 0.007, 0.013), 4.0).transformed(trans=(0.028, 0, 0.038), color="#c0392b")
    return Mesh.merge([body, nose, chuck, bit, grip, battery, trigger])


def rag() -> Mesh:
    return cloth(0.20, 0.20).transformed(trans=(-0.006, 0, 0), color="#3b86cf")


def bat() -> Mesh:
    xs = np.array([0.0, 0.001, 0.008, 0.018, 0.028, 0.04, 0.2, 0.35, 0.45, 0.55, 0.62, 0.78, 0.815, 0.833, 0.84, 0.8405])
    rs = np.array([0.0, 0.016, 0.022, 0.02, 0.0128, 0.0128, 0.0138, 0.017, 0.023, 0.029, 0.0325, 0.0335, 0.031, 0.024, 0.012, 0.0])
    wood = lathe(xs, rs, 28).transformed(color=LIGHT_WOOD)
    tx, tr = rounded_profile(0.03, 0.24, 0.0142, 0.002)
    tape = lathe(tx, tr + np.where(tr > 0, 0.0001 * np.linspace(0, 14, tr.size), 0.0), 24).transformed(color=DARK)
    return Mesh.merge([wood, tape])


def broom() -> Mesh:
    xs = np.array([0.0, 0.001, 0.006, 0.015, 1.2, 1.25, 1.251])
    rs = np.array([0.0, 0.009, 0.0125, 0.0125, 0.0125, 0.0125, 0.0])
    handle = lathe(xs, rs, 16).transformed(color="#c8372d")
    ferrule = lathe(*rounded_profile(1.215, 1.255, 0.016, 0.004), 16).transformed(color=STEEL)
    stock = rounded_box((0.022, 0.16, 0.03), 6.0).transformed(trans=(1.262, 0, 0), color="#4a4a4a")
    bristles = rounded_box((0.045, 0.155, 0.024), 8.0).transformed(trans=(1.305, 0, 0), color="#d9b04b")
    return Mesh.merge([handle, ferrule, stock, bristles])


def spade() -> Mesh:
    # a long-handled spade: a D-grip at the top, the shaft, a steel blade whose tip is the contact
    grip = rounded_box((0.02, 0.065, 0.014), 4.0).transformed(trans=(0.0, 0, 0), color=DARK)
    xs = np.array([0.0, 0.001, 0.01, 0.02, 1.10, 1.15, 1.151])
    rs = np.array([0.0, 0.013, 0.0165, 0.0165, 0.0165, 0.0185, 0.0])
    shaft = lathe(xs, rs, 16).transformed(color=WOOD)
    blade = rounded_box((0.125, 0.095, 0.004), 3.0).transformed(trans=(1.275, 0, 0), color=STEEL)
    return Mesh.merge([grip, shaft, blade])


def axe() -> Mesh:
    """A splitting axe: an 0.8 m hickory handle swelling to a knob at the butt, and a steel head
    (about 1.5 kg) whose edge, 10 cm below the handle's line, leads the strike (−z)."""
    xs = np.array([0.0, 0.002, 0.01, 0.03, 0.05, 0.3, 0.6, 0.72, 0.8, 0.801])
    rs = np.array([0.0, 0.017, 0.02, 0.019, 0.0155, 0.0145, 0.0145, 0.016, 0.016, 0.0])
    handle = lathe(xs, rs, 20).transformed(color=WOOD)
    eye = rounded_box((0.022, 0.017, 0.028), 5.0).transformed(trans=(0.76, 0, 0.012), color=STEEL)
    cheek = rounded_box((0.026, 0.012, 0.04), 4.0).transformed(trans=(0.76, 0, -0.045), color=STEEL)
    bit = rounded_box((0.04, 0.005, 0.018), 2.0).transformed(trans=(0.76, 0, -0.085), color="#d7dde3")
    return Mesh.merge([handle, eye, cheek, bit])


TOOL_MESHES = {"hammer": hammer, "drill": drill, "rag": rag, "bat": bat, "broom": broom, "spade": spade, "axe": axe}


def tool_mesh(kind: str) -> Mesh:
    try:
        return TOOL_MESHES[kind]()
    except KeyError:
        raise KeyError(f"no model for tool kind {kind!r}; models: {', '.join(TOOL_MESHES)}") from None


@dataclass(frozen=True)
class Grasp:
    """How a hand holds the tool, in the tool frame: fingers closed around a cylinder (wrap) or a
    flat palm on a surface whose normal is `axis` (flat). `palm` overrides the palm's side."""

    style: str                       # "wrap" or "flat"
    point: tuple[float, float, float]
    axis: tuple[float, float, float]
    radius: float
    palm: tuple[float, float, float] | None = None


_DRILL_GRIP_AXIS = tuple(_rot_y(12.0) @ np.array([0.0, 0.0, 1.0]))

GRASPS: dict[str, dict[str, Grasp]] = {
    "hammer": {"right": Grasp("wrap", (0, 0, 0), (1, 0, 0), 0.0158),
               "left": Grasp("wrap", (0, 0, 0), (1, 0, 0), 0.0158)},
    "bat": {"right": Grasp("wrap", (0, 0, 0), (1, 0, 0), 0.0142),
            "left": Grasp("wrap", (0, 0, 0), (1, 0, 0), 0.0142)},
    "axe": {"right": Grasp("wrap", (0, 0, 0), (1, 0, 0), 0.0145),
            "left": Grasp("wrap", (0, 0, 0), (1, 0, 0), 0.0155)},
    "broom": {"right": Grasp("wrap", (0, 0, 0), (1, 0, 0), 0.0125),
              "left": Grasp("wrap", (0, 0, 0), (1, 0, 0), 0.0125)},
    "spade": {"right": Grasp("wrap", (0, 0, 0), (0, 1, 0), 0.014),
              "left": Grasp("wrap", (0, 0, 0), (1, 0, 0), 0.0165)},
    "drill": {"right": Grasp("wrap", (0, 0, 0), _DRILL_GRIP_AXIS, 0.019, palm=(-1.0, 0.0, 0.0)),
              "left": Grasp("wrap", (0, 0, 0.09), (1, 0, 0), 0.036)},
    "rag": {"right": Grasp("flat", (0, 0, 0), (1, 0, 0), 0.0),
            "left": Grasp("flat", (0, 0, 0), (1, 0, 0), 0.0)},
}

# Grasp-cylinder approximations of each tool for the floor's contact shadow: (a, b, radius) in the
# tool frame.
SHADOW_CAPSULES = {
    "hammer": [((0, 0, 0), (0.31, 0, 0), 0.014), ((0.30, 0, -0.03), (0.29, 0, 0.08), 0.016)],
    "drill": [((-0.07, 0, 0.09), (0.19, 0, 0.09), 0.034), ((0, 0, -0.09), (0.0, 0, 0.06), 0.025)],
    "rag": [((0, 0, -0.07), (0, 0, 0.07), 0.05)],
    "bat": [((0, 0, 0), (0.4, 0, 0), 0.015), ((0.45, 0, 0), (0.82, 0, 0), 0.03)],
    "broom": [((0, 0, 0), (1.25, 0, 0), 0.012), ((1.3, -0.13, 0), (1.3, 0.13, 0), 0.035)],
    "spade": [((0, 0, 0), (1.15, 0, 0), 0.017), ((1.15, 0, 0), (1.40, 0, 0), 0.05)],
    "axe": [((0, 0, 0), (0.8, 0, 0), 0.016), ((0.76, 0, 0.03), (0.76, 0, -0.1), 0.02)],
}
