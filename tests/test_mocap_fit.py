"""Learned posture maps fitted to real actors: the held-out split, model selection that never sees
it, the refinement against the animated avatar, and `toolpuppet calibrate posture --from-bvh` writing a model and a profile that animates."""

import time

import numpy as np
import pytest

from toolpuppet.app.cli import main
from toolpuppet.app.mocap import import_mocap
from toolpuppet.app.naturalness import score_take
from toolpuppet.app.profiles import CALIBRATION_DIR, load_profile
from toolpuppet.core.learned_map import LearnedMap
from toolpuppet.core.mocap_fit import (ActorClip, fit_frames, fit_posture_from_clips, fit_profile_to_actors, fit_table,
                                       held_out_frames)
from toolpuppet.core.posture_map import TableMap

HAMMER = CALIBRATION_DIR / "mocap" / "cmu_62_08_hammering_nail.bvh"


def test_split_holds_out_the_last_share_and_fits_the_rest():
    for n in (3, 10, 42, 77):
        h, f = held_out_frames(n), fit_frames(n)
        assert len(h) >= 1 and len(f) >= 2
        assert np.array_equal(np.r_[f, h], np.arange(n))
    assert list(held_out_frames(77)) == list(range(54, 77))
    with pytest.raises(ValueError):
        held_out_frames(10, 1.5)


def _clips(rng, n_clips):
    X, Y = [], []
    for _ in range(n_clips):
        x = rng.uniform(0, 1, (60, 1))
        X.append(x)
        Y.append(np.c_[np.sin(3 * x[:, 0]), 0.1 * x[:, 0]] + rng.normal(0, 0.01, (60, 2)))
    return X, Y


@pytest.mark.parametrize("n_clips", [1, 3])
def test_held_out_frames_never_reach_the_fit(n_clips):
    rng = np.random.default_rng(9)
    X, Y = _clips(rng, n_clips)
    a = fit_posture_from_clips(["u"], ["p", "q"], X, Y)
    spoiled = [y.copy() for y in Y]
    for y in spoiled:
        y[held_out_frames(len(y))] = 1e3               # wild values on the held-out frames only
    b = fit_posture_from_clips(["u"], ["p", "q"], X, spoiled)
    assert a.smoothing == b.smoothing and a.frames_fitted == b.frames_fitted == n_clips * 42
    np.testing.assert_array_equal(a.model.weights, b.model.weights)
    assert b.held_out_rms["p"] > 100 and a.held_out_rms["p"] < 0.1
    assert a.cv_kind == ("leave-one-clip-out" if n_clips > 1 else "held out by time")


def test_calibrate_posture_from_bvh_writes_a_model_and_a_profile_that_animates(tmp_path, capsys):
    dest = tmp_path / "hammer.toml"
    assert main(["calibrate", "posture", "--tool", "hammer", "--from-bvh", str(HAMMER),
                 "--outputs", "forward_bend,side_bend,knee_l,knee_r", "--output", str(dest)]) == 0
    text = capsys.readouterr().out
    assert "held out by time, never fitted: cmu_62_08_hammering_nail.bvh frames 29-41 of 42" in text
    prof = load_profile(dest)
    prov = prof.extras["provenance"]["posture"]
    assert "cmu_62_08_hammering_nail.bvh frames 29-41 of 42" in prov["note"] and prov["samples"] == 29
    model = LearnedMap.load(tmp_path / "hammer_posture.npz")
    # the halves' bend and squat stay the profile's authored table (posture.learned.plus)
    assert set(model.outputs) == {"forward_bend", "side_bend", "knee_l", "knee_r"}
    assert set(prof.posture.outputs) == set(model.outputs) | {"bend", "squat"}
    # the profile's sections are edited in place: its comments and the joined table stay
    shipped, written = (CALIBRATION_DIR / "hammer.toml").read_text(), dest.read_text()
    assert written.startswith(shipped[:shipped.index("schema")]) and "[posture.table]" in written
    # the avatar animated with it bends over the nail as the actor does, on frames it never saw
    nat = score_take(import_mocap(HAMMER, prof), held_out_frames(42))
    assert np.degrees(nat.rows["blend+IK"]["forward_bend"]["rms"]) < 3.0
    assert np.degrees(nat.rows["IK-only"]["forward_bend"]["rms"]) > 20.0


def test_a_profile_moved_by_the_vocabulary_alone_is_fitted_without_halves(tmp_path, capsys):
    """The bat has no [upper]/[lower] blend: its map is the vocabulary only, over its signed arc L and
    the hands' clock F."""
    dest = tmp_path / "bat.toml"
    golf = HAMMER.parent / "cmu_64_01_golf_swing.bvh"
    assert main(["calibrate", "posture", "--tool", "bat", "--from-bvh", str(golf), "--rounds", "0",
                 "--outputs", "pelvis_yaw,chest_yaw", "--output", str(dest)]) == 0
    model = LearnedMap.load(tmp_path / "bat_posture.npz")
    assert model.inputs == ("L", "F") and set(model.outputs) == {"pelvis_yaw", "chest_yaw"}
    assert load_profile(dest).upper.param is None


def test_refining_against_the_animated_avatar_removes_what_the_base_poses_already_give():
    # the hammer's base poses already lower the pelvis and bend the trunk; a map fitted to the
    # actor's own figures adds them again (rounds=0), the refined one does not
    prof = load_profile("hammer")
    take = import_mocap(HAMMER, prof)
    names = ("forward_bend", "pelvis_drop")
    x = np.asarray(take.blend["Z"], float)[:, None]
    y = np.stack([take.posture["forward_bend"], take.posture["pelvis_drop"]], -1)
    clip = ActorClip(take.tool_pos, take.tool_quat, take.t, x, y)
    raw = fit_profile_to_actors(prof, names, [clip], rounds=0)
    refined = fit_profile_to_actors(prof, names, [clip], rounds=2)
    assert raw.avatar_fit_rms["pelvis_drop"] > 0.01 and refined.avatar_fit_rms["pelvis_drop"] < 0.005
    assert refined.avatar_held_out_rms["forward_bend"] < 0.5 * raw.avatar_held_out_rms["forward_bend"]


def test_a_table_is_fitted_to_the_frames_by_least_squares():
    """Node values are the least-squares fit of noisy frames of a piecewise-linear posture; the
    second-difference weight straightens them, and a node no frame reaches is carried on straight."""
    rng = np.random.default_rng(3)
    x = rng.uniform(0.0, 1.0, 400)
    truth = TableMap(["R"], [0.0, 0.5, 1.0], {"bend": [0.0, 0.4, 0.2]})
    y = truth({"R": x})["bend"] + rng.normal(0, 0.02, x.size)
    exact = fit_table(["R"], ["bend"], x, y[:, None], [0.0, 0.5, 1.0])
    np.testing.assert_allclose(exact.values["bend"], [0.0, 0.4, 0.2], atol=0.01)
    stiff = fit_table(["R"], ["bend"], x, y[:, None], [0.0, 0.5, 1.0], smoothing=1e4)
    bent = lambda v: abs(v[0] - 2 * v[1] + v[2])  # noqa: E731
    assert bent(stiff.values["bend"]) < 1e-3 and bent(exact.values["bend"]) > 0.5
    beyond = fit_table(["R"], ["bend"], x, (0.3 * x)[:, None], [0.0, 0.5, 1.0, 1.5], smoothing=1e-3)
    np.testing.assert_allclose(beyond.values["bend"], [0.0, 0.15, 0.3, 0.45], atol=1e-6)
    with pytest.raises(ValueError, match="one input"):
        fit_table(["R", "Z"], ["bend"], np.zeros((4, 2)), np.zeros((4, 1)), [0.0, 1.0])


def test_calibrate_posture_from_bvh_writes_a_table(tmp_path, capsys):
    """`--table N`: N nodes over the fitted frames' range of the one input, the values in the
    profile's [posture.table] (no model file), the split in the provenance."""
    sweep = HAMMER.parent / "cmu_143_28_sweeping_push_broom.bvh"
    dest = tmp_path / "broom.toml"
    assert main(["calibrate", "posture", "--tool", "broom", "--from-bvh", str(sweep), "--table", "4", "--rounds", "1",
                 "--outputs", "forward_bend,knee_l", "--output", str(dest)]) == 0
    assert "table of 4 nodes" in capsys.readouterr().out
    prof = load_profile(dest)
    assert isinstance(prof.posture, TableMap) and set(prof.posture.outputs) == {"forward_bend", "knee_l"}
    take = import_mocap(sweep, prof)
    seen = np.asarray(take.blend["R"])[fit_frames(len(take.t))]
    np.testing.assert_allclose(prof.posture.nodes[0][[0, -1]], [seen.min(), seen.max()], atol=1e-4)
    assert "cmu_143_28_sweeping_push_broom.bvh frames 50-70 of 71" in prof.extras["provenance"]["posture"]["note"]
    assert list(tmp_path.iterdir()) == [dest]
    assert main(["calibrate", "posture", "--tool", "bat", "--from-bvh", str(sweep), "--table", "1",
                 "--output", str(dest)]) == 2


def test_calibrate_posture_from_bvh_refuses_a_bad_clip_and_writes_nothing(tmp_path, capsys):
    bad = tmp_path / "bad.bvh"
    bad.write_text(HAMMER.read_text().replace("Frames: 42", "Frames: 0"))
    dest = tmp_path / "hammer.toml"
    assert main(["calibrate", "posture", "--tool", "hammer", "--from-bvh", str(HAMMER), str(bad),
                 "--output", str(dest)]) == 2
    assert "bad.bvh" in capsys.readouterr().out
    assert list(tmp_path.iterdir()) == [bad]
    assert main(["calibrate", "posture", "--tool", "hammer", "--from-bvh", str(HAMMER), "--outputs", "elbow",
                 "--output", str(dest)]) == 2
    assert "'elbow' is not a measured posture name" in capsys.readouterr().out


WASHING = HAMMER.parent / "cmu_143_27_washing_window.bvh"


def test_a_clip_argument_names_its_mirror_and_its_frames():
    from toolpuppet.app.calibrate_mocap import ClipSpec, parse_clip_spec
    from toolpuppet.core.errors import ConfigError
    assert parse_clip_spec("a.bvh") == ClipSpec("a.bvh")
    assert parse_clip_spec("dir/a.bvh@mirror@0-27") == ClipSpec("dir/a.bvh", True, (0, 27))
    assert parse_clip_spec("a.bvh@38-52") == ClipSpec("a.bvh", False, (38, 52))
    assert parse_clip_spec("me@home.bvh@3-9") == ClipSpec("me@home.bvh", False, (3, 9))   # not an option: the name's
    with pytest.raises(ConfigError, match="must come after"):
        parse_clip_spec("a.bvh@9-3")


def test_frames_named_for_a_fit_may_not_be_held_out(tmp_path, capsys):
    dest = tmp_path / "rag.toml"
    assert main(["calibrate", "posture", "--tool", "rag", "--from-bvh", f"{WASHING}@40-60", "--output", str(dest)]) == 2
    out = capsys.readouterr().out
    assert "cannot fit cmu_143_27_washing_window.bvh frames 40-60" in out and "fitted frames 0-52" in out
    assert not dest.exists()


def test_a_function_map_keeps_its_expressions_and_gets_its_constants(tmp_path, capsys):
    """The rag's map: its expressions are the structure, the washer (his right-hand wiping and, mirrored,
    his left-hand wiping) fits their constants; on frames the fit never saw the avatar then turns,
    leans and shifts its weight as he does, with its hand on his."""
    dest = tmp_path / "rag.toml"
    assert main(["calibrate", "posture", "--tool", "rag", "--from-bvh", f"{WASHING}@38-52", f"{WASHING}@mirror@0-27",
                 "--output", str(dest)]) == 0
    assert "function map's constants" in capsys.readouterr().out
    prof, shipped = load_profile(dest), load_profile("rag")
    texts = lambda p: {o: e.text for o, e in p.posture.expressions.items()}  # noqa: E731
    assert texts(prof) == texts(shipped)
    assert prof.posture.constants == pytest.approx(shipped.posture.constants, rel=1e-4)
    c = prof.posture.constants
    assert c["yaw_x"] < 0 and c["chest_x"] < c["yaw_x"]        # both turn toward the rag, the chest further
    assert c["lean_0"] > 0.05 and c["shift_0"] > 0.01          # hips into the wall, weight on the far foot
    prov = prof.extras["provenance"]["posture"]
    assert prov["samples"] == 43 and "mirrored frames 0-27" in prov["source"]
    nat = score_take(import_mocap(WASHING, prof), held_out_frames(75))
    assert nat.hands["blend+IK"]["reachable"] == 1.0
    rows = nat.rows["blend+IK"]
    assert np.degrees(rows["chest_yaw"]["rms"]) < 10 and rows["pelvis_shift_x"]["rms"] < 0.02
    # the same structure fitted without the mirrored half sees only a hand left of the shoulder:
    # its turn's slope has the wrong sign (the chest turning away from a rag to the right)
    one = tmp_path / "one.toml"
    assert main(["calibrate", "posture", "--tool", "rag", "--from-bvh", f"{WASHING}@38-52", "--output", str(one)]) == 0
    assert load_profile(one).posture.constants["yaw_x"] > 0


def test_a_learned_map_predicts_a_session_on_the_calling_thread():
    """The axe's fitted map (calibration/axe_posture.npz) over a one-minute batch spends its CPU time
    on the calling thread: as one matrix product it went to a multi-threaded BLAS, whose threads
    doubled the batch's CPU time on a 2-core machine for no gain (#12). The same figures as the
    product of its kernel matrix and weights, to rounding."""
    lm = load_profile("axe").posture.maps[0]       # the learned part (the grip's slide is joined to it)
    assert isinstance(lm, LearnedMap)
    X = np.random.default_rng(3).uniform(lm.lo - 0.1, lm.hi + 0.1, (3600, len(lm.inputs)))
    U = np.clip((X - lm.lo) / (lm.hi - lm.lo), 0.0, 1.0)
    r = np.sqrt(((U[:, None, :] - lm.centres[None]) ** 2).sum(axis=-1))
    phi = np.where(r > 0.0, r * r * np.log(np.where(r > 0.0, r, 1.0)), 0.0)
    # the reference by einsum's own loops: a BLAS product here would wake the threads whose
    # spinning the measurement below must not see
    want = np.einsum("nk,ko->no", phi, lm.weights) + lm.poly[0] + np.einsum("ni,io->no", U, lm.poly[1:])
    assert np.allclose(lm.predict(X), want, rtol=0.0, atol=1e-9)

    def elsewhere(work):
        """CPU time other threads of this process spend while `work` runs (s)."""
        p0, t0 = time.process_time(), time.thread_time()
        work()
        return (time.process_time() - p0) - (time.thread_time() - t0)

    def plain_python():       # 10 ms on this thread alone: what other threads spend anyway meanwhile
        t0 = time.thread_time()
        while time.thread_time() - t0 < 0.01:
            pass

    anyway = elsewhere(plain_python)       # before any product: a BLAS thread's spin would count here
    spent = min(elsewhere(lambda: lm.predict(X)) for _ in range(5)) - max(anyway, 0.0)
    assert spent < 1e-3, f"{spent * 1e3:.1f} ms of CPU time on other threads"
