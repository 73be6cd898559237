"""A real VRM client: the exported .glb (a VRM 1.0 model) and .vrma served over loopback HTTP to
three.js with @pixiv/three-vrm and @pixiv/three-vrm-animation in Debian's headless chromium
(driven by puppeteer-core, tests/browser/drive.cjs); the hands' world positions it reads at several
times must be on the tool's grips (<= 5 mm), both playing the .vrma on the normalised humanoid and
playing the model's own animation. Skipped, naming what is missing, where no browser, node or the
npm packages (make test installs them into .venv/node) are found."""

import functools
import http.server
import json
import os
import shutil
import subprocess
import threading
from pathlib import Path

import numpy as np
import pytest

from toolpuppet.app.export_gltf import write_glb
from toolpuppet.app.export_vrma import write_vrma
from toolpuppet.app.profiles import load_profile
from toolpuppet.app.retarget import GLTF_FROM_WORLD
from toolpuppet.core import Animator, motion

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "tests" / "browser"
NPM = ("three", "@pixiv/three-vrm", "@pixiv/three-vrm-animation", "puppeteer-core")
SIDE = {"left": ("l_", "leftHand"), "right": ("r_", "rightHand")}
GRIP_TOL = 0.005


def _browser():
    """(chromium, node, node_modules) or a skip naming what is missing."""
    chromium = os.environ.get("TOOLPUPPET_CHROMIUM") or shutil.which("chromium") or shutil.which("chromium-browser")
    node = shutil.which("node")
    modules = Path(os.environ.get("TOOLPUPPET_NODE_MODULES", ROOT / ".venv" / "node" / "node_modules"))
    missing = [] if chromium else ["chromium (apt-get install chromium; .ci/run installs it)"]
    if not node:
        missing.append("node")
    missing += [f"npm package {p} in {modules} (make test installs it)" for p in NPM if not (modules / p).is_dir()]
    if missing:
        pytest.skip("no headless VRM client: missing " + ", ".join(missing))
    return chromium, node, modules


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    """A loopback HTTP server over a folder holding the page and node_modules; yields (folder, base URL)."""
    chromium, node, modules = _browser()
    root = tmp_path_factory.mktemp("www")
    (root / "node_modules").symlink_to(modules, target_is_directory=True)
    shutil.copy(PAGE / "check_vrm.html", root / "check_vrm.html")
    handler = functools.partial(_QuietHandler, directory=str(root))
    server = http.server.ThreadingHTTPServer(("127.0.0.1", 0), handler)
    threading.Thread(target=server.serve_forever, daemon=True).start()
    try:
        yield root, f"http://127.0.0.1:{server.server_address[1]}", chromium, node, modules
    finally:
        server.shutdown()
        server.server_close()


class _QuietHandler(http.server.SimpleHTTPRequestHandler):
    extensions_map = {**http.server.SimpleHTTPRequestHandler.extensions_map, ".js": "text/javascript",
                      ".glb": "model/gltf-binary", ".vrma": "model/gltf-binary"}

    def log_message(self, *args) -> None:
        pass


def run_page(served, model: str, anim: str | None, times, nodes, bones: dict | None = None) -> dict:
    """The page's result for `model` (and `anim`); `bones` (VRM name → node index) for a plain glTF."""
    _, base, chromium, node, modules = served
    url = (f"{base}/check_vrm.html?model=/{model}&times={','.join(f'{t:.6f}' for t in times)}"
           f"&nodes={','.join(nodes)}" + (f"&anim=/{anim}" if anim else "")
           + (f"&bones={','.join(f'{b}={n}' for b, n in bones.items())}" if bones else ""))
    r = subprocess.run([node, str(PAGE / "drive.cjs"), chromium, url, "90000"], capture_output=True, text=True,
                       timeout=180, env=dict(os.environ, NODE_PATH=str(modules)))
    assert r.returncode == 0, r.stderr[-2000:]
    out = json.loads(r.stdout.strip().splitlines()[-1])
    assert "error" not in out, f"{out['error']}\n" + "\n".join(out["logs"])
    return out["result"]


@pytest.mark.parametrize("tool", ["drill", "hammer"])
def test_three_vrm_plays_the_hands_onto_the_grips(served, tool):
    root = served[0]
    prof = load_profile(tool)
    t = np.arange(90) / 30.0
    pos, q = motion(prof.motions[0])(t)
    pose = Animator(prof).animate(pos, q, t)
    write_glb(root / f"{tool}.glb", pose, t, prof.tool)
    write_vrma(root / f"{tool}.vrma", pose, t)
    keys = [0, 17, 44, 61, 89]
    grips = [SIDE[s][0] + "hand" for s in pose.hand_targets]
    res = run_page(served, f"{tool}.glb", f"{tool}.vrma", t[keys], grips)
    assert res["metaVersion"] == "1"
    assert res["vrmaDuration"] == pytest.approx(t[-1], abs=1e-4)
    G = GLTF_FROM_WORLD
    for played in ("vrma", "own"):
        rows = res[played]
        assert len(rows) == len(keys)
        for k, row in zip(keys, rows):
            for side, (target, _) in pose.hand_targets.items():
                prefix, bone = SIDE[side]
                grip = np.array(row["nodes"][prefix + "hand"])
                err = np.linalg.norm(grip - G @ target[k])
                assert err <= GRIP_TOL, f"{played}: {side} grip {err * 1e3:.2f} mm off the tool at t={t[k]:.3f}s"
                wrist = np.array(row["bones"][bone])
                np.testing.assert_allclose(wrist, G @ pose.position(prefix + "wrist")[k], atol=GRIP_TOL)
            for bone, joint in (("hips", "pelvis"), ("head", "head"), ("leftFoot", "l_ankle")):
                np.testing.assert_allclose(row["bones"][bone], G @ pose.position(joint)[k], atol=GRIP_TOL)


@pytest.fixture(scope="module")
def test_avatars(tmp_path_factory):
    pytest.importorskip("toolpuppet.app.avatars.make_test", reason="the avatar loader (app/avatars) is not here")
    from toolpuppet.app.avatars.make_test import write_test_avatars
    return write_test_avatars(tmp_path_factory.mktemp("avatars"))


@pytest.fixture(scope="module", params=[("vrm1", "drill"), ("vrm0", "drill"), ("vrm1", "hammer"), ("mixamo", "drill")],
                ids=lambda p: "-".join(p))
def avatar_played(request, served, test_avatars):
    """A project test avatar (VRM 1.0 facing +Z; VRM 0.x facing −Z with an A-pose bind; a Mixamo
    glTF, which three.js plays without three-vrm and with no .vrma): a tool solved on its own
    skeleton, exported as .vrma and as its own model with the animation added, played by three-vrm;
    yields the kind, avatar, pose, times, keys and, per way of playing, each
    key's grip points (our world) carried by the hand bones three-vrm placed."""
    pytest.importorskip("toolpuppet.app.avatars.avatar", reason="the avatar loader (app/avatars) is not here")
    from toolpuppet.app.avatar_motion import avatar_motion
    from toolpuppet.app.avatars.avatar import load_avatar
    from toolpuppet.app.export_avatar_glb import write_avatar_glb
    from toolpuppet.app.profiles import on_avatar
    from toolpuppet.core.skeleton import JOINT_NAMES

    (kind, tool), root = request.param, served[0]
    av = load_avatar(test_avatars[kind])
    prof = on_avatar(load_profile(tool), av)
    t = np.arange(60) / 30.0
    pos, q = motion(prof.motions[0])(t)
    pose = Animator(prof).animate(pos, q, t)
    write_avatar_glb(root / f"{kind}.glb", av, pose, t, prof.tool)
    vrm = av.format != "gltf"
    if vrm:
        write_vrma(root / f"{kind}.vrma", avatar_motion(av, pose), t)
    keys = [0, 23, 41, 59]
    res = run_page(served, f"{kind}.glb", f"{kind}.vrma" if vrm else None, t[keys], [],
                   None if vrm else {b: av.bones[b] for b in ("hips", "leftHand", "rightHand")})
    assert res["metaVersion"] == {"vrm0": "0", "vrm1": "1", "gltf": None}[av.format]
    a, o = np.asarray(av.axes), np.asarray(av.origin)
    grips = {}
    for played in ("vrma", "own") if vrm else ("own",):
        for k, row in zip(keys, res[played]):
            for side in pose.hand_targets:
                prefix, bone = SIDE[side]
                grip_bind = a @ av.fit.bind_pos[JOINT_NAMES.index(prefix + "hand")] + o
                u = np.linalg.solve(av.bind_world[av.bones[bone]], np.r_[grip_bind, 1.0])   # in the hand bone's frame
                m = np.array(row["matrices"][bone]).reshape(4, 4).T
                grips[played, side, k] = a.T @ ((m @ u)[:3] - o)
    return kind, av, pose, t, keys, grips


def test_three_vrm_plays_a_loaded_avatar_as_its_own_tree_does(avatar_played):
    """The export is exact: three-vrm's hand bones (the .vrma on the normalised humanoid, the
    model's own clip on its raw nodes) carry the grip points where the avatar's own tree does."""
    kind, av, pose, t, keys, grips = avatar_played
    own = av.hand_poses(pose)
    for (played, side, k), grip in grips.items():
        err = np.linalg.norm(grip - own[side][1][k])
        assert err <= 0.001, f"{kind} {played}: {side} grip {err * 1e3:.2f} mm from the avatar's own FK at t={t[k]:.3f}s"


def test_three_vrm_puts_a_loaded_avatars_hands_on_the_grips(avatar_played):
    """What the issue asks of a real client: the hands on the tool's grips (<= 5 mm)."""
    kind, av, pose, t, keys, grips = avatar_played
    for (played, side, k), grip in grips.items():
        err = np.linalg.norm(grip - pose.hand_targets[side][0][k])
        assert err <= GRIP_TOL, f"{kind} {played}: {side} grip {err * 1e3:.2f} mm off the tool at t={t[k]:.3f}s"
