"""Flight records and logs turned into plots and a short Markdown report."""

from __future__ import annotations

import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from gcs_tools.files import atomic_write_text
from sitl.scenarios import FlightRecord


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.png")
    fig.savefig(tmp, dpi=110, bbox_inches="tight")
    plt.close(fig)
    tmp.replace(path)
    return path


def plot_tracking(rec: FlightRecord, out_dir: Path, title: str, stem: str = "tracking") -> list[Path]:
    """3-D path vs reference and per-axis error over the scored part; returns the PNG paths."""
    idx = [i for i, s in enumerate(rec.scored) if s]
    t = [rec.t_s[i] - rec.t_s[idx[0]] for i in idx] if idx else []
    ref = [rec.ref[i] for i in idx]
    pos = [rec.pos[i] for i in idx]
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.plot(*zip(*ref, strict=True), "k--", lw=1, label="reference")
    ax.plot(*zip(*pos, strict=True), "tab:blue", lw=1.2, label="flown (truth)")
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_zlabel("z up (m)")
    ax.set_title(title)
    ax.legend()
    paths = [_save(fig, out_dir / f"{stem}_path.png")]
    fig, axes = plt.subplots(3, 1, figsize=(8, 6), sharex=True)
    for k, name in enumerate("xyz"):
        axes[k].plot(t, [(p[k] - r[k]) * 1000.0 for p, r in zip(pos, ref, strict=True)], lw=0.8)
        axes[k].set_ylabel(f"{name} error (mm)")
        axes[k].grid(True, alpha=0.3)
    axes[-1].set_xlabel("time from path start (s)")
    axes[0].set_title(title)
    paths.append(_save(fig, out_dir / f"{stem}_error.png"))
    return paths


def write_summary(out_dir: Path, title: str, result: dict, images: list[Path]) -> Path:
    """A short Markdown summary beside the plots (atomic write)."""
    lines = [f"# {title}", "", "```json", json.dumps(result, indent=2), "```", ""]
    lines += [f"![{p.stem}]({p.name})" for p in images]
    return atomic_write_text(out_dir / "summary.md", "\n".join(lines) + "\n")
