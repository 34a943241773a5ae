"""Figures of simulation results in the layout of the paper's Fig. 5 and Fig. 9.

matplotlib is imported here only, so the core import path stays light.
"""

from __future__ import annotations

import os
from pathlib import Path

from .simulator import SimulationResult

__all__ = ["plot_result"]


def plot_result(result: SimulationResult, path: str | os.PathLike[str]) -> Path:
    """Plot a result (Fig. 9 layout for the chain, Fig. 5 layout for the AFM alone) to a file.

    Parameters
    ----------
    result : SimulationResult
    path : str or path-like
        Output file; the format follows the suffix (``.svg``, ``.png``, ``.pdf``).

    Returns
    -------
    Path
        The written file.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    s = result.signals
    t = result.t
    nm = 1e9
    p = result.params
    if "F_sim" in s:
        fig, axes = plt.subplots(3, 1, figsize=(8, 8), sharex=True)
        ax = axes[0]
        ax.plot(t, s["x_tip"] * nm, label="x_tip")
        ax.plot(t, s["x_pie"] * nm, label="x_pie", ls="--")
        ax.axhline(p.surface_position_m * nm, color="0.6", lw=0.8, label="surface")
        ax.set_ylabel("nano position (nm)")
        ax.legend(loc="upper left")
        ax = axes[1]
        ax.plot(t, s["F_sim"], color="C3", label="F_sim (force on the user)")
        ax.plot(
            t, s["F_can"] * p.scale.force_scale, color="C2", lw=0.8, label="F_can x force_scale"
        )
        ax.set_ylabel("macro force (N)")
        ax.legend(loc="lower left")
        ax = axes[2]
        ax.plot(t, s["x_user"] / p.scale.position_scale * nm, label="x_user / position_scale")
        ax.plot(t, s["x_me"] * nm, label="x_me", ls="--")
        ax.plot(
            t,
            s["x_ref"] / p.scale.position_scale * nm,
            label="x_ref / position_scale",
            lw=0.8,
            color="0.5",
        )
        ax.set_ylabel("scaled position (nm)")
        ax.set_xlabel("time (s)")
        ax.legend(loc="upper left")
        for e in result.events:
            if e.kind in ("snap_in", "snap_off"):
                for a in axes:
                    a.axvline(e.time_s, color="k", lw=0.6, ls=":")
        fig.suptitle(f"{result.scenario}: chain simulation (paper Fig. 9 layout)")
    else:
        fig, axes = plt.subplots(1, 2, figsize=(11, 4.5))
        ax = axes[0]
        ax.plot(t, s["x_tip"] * nm, label="x_tip")
        ax.plot(t, s["x_pie"] * nm, label="x_pie", ls="--")
        ax.axhline(p.surface_position_m * nm, color="0.6", lw=0.8, label="surface")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("position (nm)")
        ax.legend()
        ax = axes[1]
        ax.plot(s["x_pie"] * nm, (s["x_tip"] - s["x_pie"]) * nm)
        ax.set_xlabel("piezo position x_pie (nm)")
        ax.set_ylabel("deflection x_tip - x_pie (nm)")
        for e in result.events:
            if e.kind in ("snap_in", "snap_off"):
                ax.annotate(e.kind, (0, 0), xycoords="axes fraction", alpha=0)
        fig.suptitle(
            f"{result.scenario}: AFM approach-withdrawal (paper Fig. 5 layout), "
            f"V = {p.tipsample.voltage_v:g} V"
        )
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.tmp{out.suffix}")
    # no creation date (SVG) or software tag (PNG): the same result gives the same bytes
    meta = {".svg": {"Date": None}, ".png": {"Software": None}}.get(out.suffix.lower())
    fig.savefig(tmp, metadata=meta)
    plt.close(fig)
    os.replace(tmp, out)
    return out
