"""`--report DIR`: the quality of a replayed session, as a table and as plots.

Writes into DIR:
  quality.txt    the core's quality table, blend+IK beside the IK-only baseline (core.metrics), and
                 the session's input health (samples, invalid or dropped samples, parser errors,
                 held frames, a cut-short stream)
  quality.json   the same figures, machine-readable
  params.png     blend and posture parameters over time (held frames shaded)
  hand_error.png hand position (mm) and orientation (deg) error over time, both runs
  com_margin.png centre-of-mass margin inside the support polygon (mm), both runs
Plots need matplotlib (the `report` extra: pip install 'toolpuppet[report]'); without it the
table is still written and the command says so.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from toolpuppet.core.metrics import format_table, summarise
from toolpuppet.core.quality import frame_metrics

PLOTS = ("params.png", "hand_error.png", "com_margin.png")
MISSING_MATPLOTLIB = ("report plots need matplotlib, which is not installed: pip install 'toolpuppet[report]' "
                      "(the table is written without it)")


def have_matplotlib() -> bool:
    try:
        import matplotlib  # noqa: F401
        return True
    except ImportError:
        return False


def check_report_tools() -> list[str]:
    """Lines to tell the user before the work starts (empty when everything is there)."""
    return [] if have_matplotlib() else [MISSING_MATPLOTLIB]


def session_health(rep) -> dict[str, float]:
    f = rep.frames
    return {
        "samples": f.samples, "invalid_samples": f.invalid_samples, "parser_errors": f.parser_errors,
        "device_drops": f.device_drops, "frames": len(rep.pose), "held_frames": int((~rep.pose.valid).sum()),
        "rate_hz": rep.rate, "truncated_at_byte": -1 if f.truncated_at is None else f.truncated_at,
    }


def write_report(directory, rep, baseline) -> list[str]:
    """Write the report of replay `rep` (with the IK-only `baseline` pose); returns lines for the user."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    dt = 1.0 / rep.rate
    m_ours, m_base = frame_metrics(rep.pose, dt), frame_metrics(baseline, dt)
    rows = {"blend+IK": summarise(m_ours), "IK-only": summarise(m_base)}
    health = session_health(rep)
    head = (f"session {rep.frames.directory} ({rep.tool}), {len(rep.pose)} frames at {rep.rate:g} Hz, "
            f"{rep.t[0]:.2f}-{rep.t[-1]:.2f} s\n"
            f"input: {health['samples']} samples, {health['invalid_samples']} invalid, {health['device_drops']} dropped, "
            f"{health['parser_errors']} parser errors; {health['held_frames']} frames held (no valid sample near)"
            + ("" if health["truncated_at_byte"] < 0 else f"; stream cut short at byte {health['truncated_at_byte']}")
            + "\n\n")
    (d / "quality.txt").write_text(head + format_table(rows) + "\n", encoding="utf-8")
    clean = {k: {m: (v if math.isfinite(v) else None) for m, v in r.items()} for k, r in rows.items()}
    (d / "quality.json").write_text(json.dumps({"session": health, "metrics": clean}, indent=2, sort_keys=True),
                                    encoding="utf-8")
    lines = [f"wrote {d / 'quality.txt'}", format_table(rows)]
    if not have_matplotlib():
        return lines + [MISSING_MATPLOTLIB]
    _plots(d, rep, m_ours, m_base)
    return lines + [f"wrote {', '.join(str(d / p) for p in PLOTS)}"]


def _shade_held(ax, t, valid) -> None:
    held = ~np.asarray(valid, bool)
    if not held.any():
        return
    edges = np.flatnonzero(np.diff(np.r_[0, held.astype(int), 0]))
    for a, b in zip(edges[::2], edges[1::2]):
        ax.axvspan(t[a], t[min(b, len(t)) - 1], color="0.85", lw=0, zorder=0)


def _plots(d: Path, rep, m_ours, m_base) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t, valid = rep.t, rep.pose.valid
    meta = {"Software": None}

    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for k, v in rep.pose.blend.items():
        axes[0].plot(t, np.broadcast_to(v, t.shape), label=k)
    for k, v in rep.pose.posture.items():
        axes[1].plot(t, np.broadcast_to(v, t.shape), label=k)
    axes[0].set_ylabel("blend parameter")
    axes[1].set_ylabel("posture parameter")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        _shade_held(ax, t, valid)
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{rep.tool}: blend and posture parameters (grey: held frames)")
    fig.tight_layout()
    fig.savefig(d / "params.png", dpi=90, metadata=meta)
    plt.close(fig)

    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True)
    for label, m, style in (("blend+IK", m_ours, "-"), ("IK-only", m_base, "--")):
        axes[0].plot(t, 1e3 * np.nanmax(np.atleast_2d(m["hand_pos_err"].T).T, axis=-1), style, label=label)
        axes[1].plot(t, np.degrees(np.nanmax(np.atleast_2d(m["hand_ang_err"].T).T, axis=-1)), style, label=label)
    axes[0].set_ylabel("hand position error (mm)")
    axes[1].set_ylabel("hand orientation error (deg)")
    axes[1].set_xlabel("t (s)")
    for ax in axes:
        _shade_held(ax, t, valid)
        ax.legend(loc="upper right", fontsize=8)
        ax.grid(alpha=0.3)
    fig.suptitle(f"{rep.tool}: hand on grip, worst hand")
    fig.tight_layout()
    fig.savefig(d / "hand_error.png", dpi=90, metadata=meta)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(9, 3.5))
    for label, m, style in (("blend+IK", m_ours, "-"), ("IK-only", m_base, "--")):
        ax.plot(t, 1e3 * m["com_margin"], style, label=label)
    ax.axhline(0.0, color="k", lw=0.8)
    _shade_held(ax, t, valid)
    ax.set_ylabel("COM margin (mm)")
    ax.set_xlabel("t (s)")
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    ax.set_title(f"{rep.tool}: centre of mass inside the support polygon (> 0 inside)")
    fig.tight_layout()
    fig.savefig(d / "com_margin.png", dpi=90, metadata=meta)
    plt.close(fig)
