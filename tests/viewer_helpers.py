"""The offscreen renderer the viewer tests share: one 320x240 EGL SceneRenderer per test module,
skipped with the reason where there is no EGL (no Mesa)."""

import pytest

W, H = 320, 240


@pytest.fixture(scope="module")
def renderer():
    from toolpuppet.app.viewer import SceneRenderer
    try:
        r = SceneRenderer.headless((W, H), samples=0)
    except Exception as e:  # no EGL / no Mesa
        pytest.skip(f"no offscreen EGL context: {e}")
    yield r
    r.release()
