"""A posture map fitted to motion-capture clips, with frames held out.

Each clip's last `share` of frames (`held_out_frames`) is held out by time and never fitted on, so
the naturalness score can be taken on frames no model saw; the rest (`fit_frames`), or the frames of
it a clip names (`ActorClip.rows`, e.g. those where the tool's hand is at work), is fitted. The
map's ridge term λ is chosen on the fitted part alone: leave-one-clip-out where there are several
clips (each clip predicted by the fit to the others), else the fitted part's own last `share` held
out by time. The choice minimises the mean over outputs of the RMS error over the output's spread
(so degrees and millimetres weigh alike).

The map is the learned RBF interpolant (core.learned_map), or with `nodes` a one-input table
(core.posture_map.TableMap, the cheap kind on the live frame) whose node values are the least-squares
fit of the frames, λ then weighing the node values' second differences (a straight line costs
nothing; nodes no frame reaches are carried on straight), or with `function` a function map's
constants (its expressions, the structure, stay as written; no λ).

`fit_profile_to_actors` then makes the map's outputs what the animated avatar shows, whatever the
animator does with them (an offset on top of the blended base poses, or an absolute value): it
animates every clip with the fitted map, measures the avatar as the actor is measured, adds the
miss to each fitted frame's target (y ← y + (actor − avatar), angles wrapped) and refits, `rounds`
times. Held-out frames are only ever animated and measured, never targets.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .animator import Animator
from .calibration_fits import fit_function
from .grip import SLIDE_OUTPUTS
from .learned_map import LearnedMap
from .naturalness import FOLLOW, avatar_posture
from .posture_map import FunctionMap, JoinedMap, PostureMap, TableMap
from .posture_measure import ANGLES, MEASURES, wrap_angle
from .profile import ToolProfile

HELD_OUT_SHARE = 0.3
SLIDES = tuple(SLIDE_OUTPUTS.values())   # sliding grips' hands along the handle (the take's fit, the avatar's posture)
MEASURED = (*MEASURES, FOLLOW, *SLIDES)   # what an actor and an avatar are both measured in
SMOOTHING_GRID = (1e-3, 1e-2, 1e-1, 1.0)


def held_out_frames(n: int, share: float = HELD_OUT_SHARE) -> np.ndarray:
    """The frames a fit never sees: the last round(share · n) of n (at least one, at most n − 2)."""
    if not 0.0 < share < 1.0:
        raise ValueError(f"held-out share {share} is not between 0 and 1")
    k = min(max(1, int(round(share * n))), n - 2)
    if k < 1:
        raise ValueError(f"{n} frames are too few to hold any out")
    return np.arange(n - k, n)


def fit_frames(n: int, share: float = HELD_OUT_SHARE) -> np.ndarray:
    """The frames a fit uses: all but `held_out_frames`."""
    return np.arange(n - len(held_out_frames(n, share)))


def chosen_frames(n: int, rows: Sequence[int] | None, share: float = HELD_OUT_SHARE) -> np.ndarray:
    """`rows` (sorted, unique) where given, else `fit_frames`; ValueError if a row is held out or
    outside the clip."""
    free = fit_frames(n, share)
    if rows is None:
        return free
    r = np.unique(np.asarray(rows, dtype=int))
    if len(r) < 2 or r[0] < 0 or r[-1] > free[-1]:
        raise ValueError(f"frames {r[0] if len(r) else '-'}-{r[-1] if len(r) else '-'} are not two or more "
                         f"of the fitted frames 0-{free[-1]} (the last {n - len(free)} of {n} are held out)")
    return r


@dataclass
class MocapFit:
    """The fitted map, its λ (None for a function map), and per output the RMS at the fitted
    frames, in validation (`cv`, by `cv_kind`) and on the held-out frames."""

    model: PostureMap
    smoothing: float | None
    fit_rms: dict[str, float]
    cv_rms: dict[str, float]
    cv_kind: str
    held_out_rms: dict[str, float]
    frames_fitted: int


def fit_table(inputs: Sequence[str], outputs: Sequence[str], X: np.ndarray, Y: np.ndarray, nodes: np.ndarray, *,
              smoothing: float = 0.0) -> TableMap:
    """A one-input table at `nodes` fitted to M examples X (M, 1) → Y (M, k): the node values v (n, k)
    minimise ‖B v − Y‖² + λ M ‖D v‖², B (M, n) the table's own interpolation weights of each example
    (clamped outside the nodes), D the second differences of neighbouring nodes."""
    if len(inputs) != 1:
        raise ValueError(f"a fitted table takes one input, not {len(inputs)} ({', '.join(inputs)})")
    nodes = np.asarray(nodes, dtype=float)
    n = nodes.size
    hats = TableMap(inputs, nodes, {f"n{j}": np.eye(n)[j] for j in range(n)})
    b = np.stack([v for v in hats({inputs[0]: np.asarray(X, float).reshape(-1)}).values()], axis=-1)
    d = np.diff(np.eye(n), 2, axis=0) * np.sqrt(smoothing * len(b))
    v = np.linalg.lstsq(np.vstack([b, d]), np.vstack([np.asarray(Y, float), np.zeros((len(d), Y.shape[1]))]),
                        rcond=None)[0]
    return TableMap(inputs, nodes, {o: v[:, k] for k, o in enumerate(outputs)})


def _fit(inputs, outputs, X, Y, smoothing, nodes, function: FunctionMap | None = None) -> PostureMap:
    if function is not None:
        texts = {o: function.expressions[o].text for o in outputs}
        return FunctionMap(inputs, texts, fit_function(inputs, outputs, texts, function.constants, X, Y)[0])
    if nodes is None:
        return LearnedMap.fit(inputs, outputs, X, Y, smoothing=smoothing)
    return fit_table(inputs, outputs, X, Y, nodes, smoothing=smoothing)


def _predict(model: PostureMap, X: np.ndarray) -> np.ndarray:
    out = model({name: X[:, k] for k, name in enumerate(model.inputs)})
    return np.stack([np.broadcast_to(out[o], X.shape[:1]) for o in model.outputs], axis=-1)   # a constant's too


def _rms(model: PostureMap, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    e = _predict(model, X) - Y
    return np.sqrt(np.mean(e * e, axis=0))


def _validation(inputs, outputs, Xs, Ys, smoothing, share, nodes, function) -> tuple[np.ndarray, str]:
    """(k,) RMS per output of the fit part's validation, and its kind."""
    if len(Xs) >= 2:
        errs = []
        for i in range(len(Xs)):
            train_x = np.concatenate([x for j, x in enumerate(Xs) if j != i])
            train_y = np.concatenate([y for j, y in enumerate(Ys) if j != i])
            m = _fit(inputs, outputs, train_x, train_y, smoothing, nodes, function)
            errs.append(_predict(m, Xs[i]) - Ys[i])
        e = np.concatenate(errs)
        return np.sqrt(np.mean(e * e, axis=0)), "leave-one-clip-out"
    x, y = Xs[0], Ys[0]
    val = held_out_frames(len(x), share)
    tr = np.arange(val[0])
    m = _fit(inputs, outputs, x[tr], y[tr], smoothing, nodes, function)
    return _rms(m, x[val], y[val]), "held out by time"


def fit_posture_from_clips(inputs: Sequence[str], outputs: Sequence[str], X: Sequence[np.ndarray],
                           Y: Sequence[np.ndarray], *, share: float = HELD_OUT_SHARE,
                           smoothing_grid: Sequence[float] = SMOOTHING_GRID, nodes: np.ndarray | None = None,
                           rows: Sequence[Sequence[int] | None] | None = None,
                           function: FunctionMap | None = None) -> MocapFit:
    """Fit blend parameters X[i] (N_i, d) → posture Y[i] (N_i, k) of every clip i on its frames
    `rows[i]` (default: all but the held-out ones; module doc): the learned map, a table at `nodes`,
    or `function`'s constants."""
    inputs, outputs = tuple(inputs), tuple(outputs)
    parts = [chosen_frames(len(x), None if rows is None else rows[i], share) for i, x in enumerate(X)]
    held = [held_out_frames(len(x), share) for x in X]
    Xf = [np.asarray(x, float)[p] for x, p in zip(X, parts)]
    Yf = [np.asarray(y, float)[p] for y, p in zip(Y, parts)]
    spread = np.std(np.concatenate(Yf), axis=0)
    spread = np.where(spread > 1e-9, spread, 1.0)
    best = None
    for lam in (None,) if function is not None else smoothing_grid:
        cv, kind = _validation(inputs, outputs, Xf, Yf, lam, share, nodes, function)
        score = float(np.mean(cv / spread))
        if best is None or score < best[0]:
            best = (score, lam, cv, kind)
    _, lam, cv, kind = best
    x_all, y_all = np.concatenate(Xf), np.concatenate(Yf)
    model = _fit(inputs, outputs, x_all, y_all, lam, nodes, function)
    fit = _rms(model, x_all, y_all)
    ho = _rms(model, np.concatenate([np.asarray(x, float)[h] for x, h in zip(X, held)]),
              np.concatenate([np.asarray(y, float)[h] for y, h in zip(Y, held)]))
    as_dict = lambda a: {o: float(v) for o, v in zip(outputs, a)}  # noqa: E731
    return MocapFit(model, lam, as_dict(fit), as_dict(cv), kind, as_dict(ho), len(x_all))


@dataclass(frozen=True)
class ActorClip:
    """One clip to fit on: the tool trajectory, the profile's blend inputs (N, d) and the targets
    (N, k): the actor's measures, and for a name he has no measure of, what the map should give;
    `rows` the frames to fit on (None: all but the held-out ones)."""

    tool_pos: np.ndarray
    tool_quat: np.ndarray
    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    rows: np.ndarray | None = None


@dataclass
class ProfileFit:
    """`MocapFit` after the refinement, the profile with the map, and per measured output the
    animated avatar's RMS against the actor on the fitted and on the held-out frames."""

    fit: MocapFit
    profile: ToolProfile
    avatar_fit_rms: dict[str, float]
    avatar_held_out_rms: dict[str, float]
    rounds: int


def with_model(profile: ToolProfile, model: PostureMap, part: PostureMap | None = None) -> ToolProfile:
    """`profile` animated by `model` in place of its learned map, or of `part`, one map of a
    `JoinedMap` (the others joined as before: the fit leaves them as they are)."""
    pm = profile.posture
    if not isinstance(pm, JoinedMap):
        return replace(profile, posture=model)
    maps = [model, *pm.maps[1:]] if part is None else [model if m is part else m for m in pm.maps]
    return replace(profile, posture=JoinedMap(*maps))


def fitted_function(profile: ToolProfile, names: Sequence[str]) -> FunctionMap | None:
    """The function map whose constants a fit of `names` tunes: the profile's map where it is one,
    or the function part joined to a learned map that gives exactly `names` (e.g. a sliding grip's
    `grip_slide_r = "a + b * Z"` beside a learned trunk: a few physical constants where the slide
    follows the tool simply); None where a learned map (or a table) is fitted."""
    pm = profile.posture
    if isinstance(pm, FunctionMap):
        return pm
    if isinstance(pm, JoinedMap):
        return next((m for m in pm.maps[1:] if isinstance(m, FunctionMap) and set(m.outputs) == set(names)), None)
    return None


def authored_outputs(profile: ToolProfile) -> tuple[str, ...]:
    """The outputs of `profile`'s map that no fit changes: those of a `JoinedMap`'s authored part."""
    pm = profile.posture
    return tuple(o for m in pm.maps[1:] for o in m.outputs) if isinstance(pm, JoinedMap) else ()


def _avatar_measures(profile: ToolProfile, clip: ActorClip, names: Sequence[str]) -> np.ndarray:
    pose = Animator(profile).animate(clip.tool_pos, clip.tool_quat, clip.t)
    m = avatar_posture(pose)
    m.update({n: pose.posture[n] for n in SLIDES if n in pose.posture})    # the slide the hand shows (clamped)
    return np.stack([m[n] if n in MEASURED else np.full(len(clip.t), np.nan) for n in names], axis=-1)


def _misses(names, actor: np.ndarray, avatar: np.ndarray) -> np.ndarray:
    d = actor - avatar
    for k, n in enumerate(names):
        if n in ANGLES:
            d[:, k] = wrap_angle(d[:, k])
    return np.where(np.isfinite(d), d, 0.0)


def fit_profile_to_actors(profile: ToolProfile, names: Sequence[str], clips: Sequence[ActorClip], *,
                          share: float = HELD_OUT_SHARE, rounds: int = 2,
                          smoothing_grid: Sequence[float] = SMOOTHING_GRID, nodes: np.ndarray | None = None) -> ProfileFit:
    """Fit `profile`'s map to the clips (a function's constants where `fitted_function` finds one,
    else a learned map, or a table at `nodes`) and refine it against the animated avatar (module doc)."""
    inputs, names = tuple(profile.posture.inputs), tuple(names)
    function = None if nodes is not None else fitted_function(profile, names)
    targets = [c.y.astype(float).copy() for c in clips]
    rows = [chosen_frames(len(c.t), c.rows, share) for c in clips]
    refit = lambda ys, grid: fit_posture_from_clips(  # noqa: E731
        inputs, names, [c.x for c in clips], ys, share=share, smoothing_grid=grid, nodes=nodes, rows=rows,
        function=function)
    fit = refit(targets, smoothing_grid)
    for _ in range(rounds):
        prof = with_model(profile, fit.model, function)
        for c, y, r in zip(clips, targets, rows):
            y[r] += _misses(names, c.y, _avatar_measures(prof, c, names))[r]
        fit = refit(targets, (fit.smoothing,))
    prof = with_model(profile, fit.model, function)
    errs = {"fit": [], "held": []}
    for c, r in zip(clips, rows):
        miss = _misses(names, c.y, _avatar_measures(prof, c, names))
        errs["fit"].append(miss[r])
        errs["held"].append(miss[held_out_frames(len(c.t), share)])
    rms = {k: np.sqrt(np.mean(np.concatenate(v) ** 2, axis=0)) for k, v in errs.items()}   # misses: 0 where undefined
    measured = [k for k, n in enumerate(names) if n in MEASURED]
    return ProfileFit(fit, prof, {names[k]: float(rms["fit"][k]) for k in measured},
                      {names[k]: float(rms["held"][k]) for k in measured}, rounds)
