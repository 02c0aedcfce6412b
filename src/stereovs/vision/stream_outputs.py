"""Outputs of ``stereovs track``: ``frames.csv``, ``summary.json``, plots, the overlay strip.

* ``frames.csv`` — one row per input frame, written and flushed as the frame is processed (an
  interrupted run keeps every row): :data:`COLUMNS` (plus :data:`ROBOT_COLUMNS` with
  ``--robot``). Screw ``vx vy vz`` in m/s and ``wx_deg wy_deg wz_deg`` in deg/s (rig frame,
  the law's command; zero unless the frame is ``tracking`` or ``recovered``); the estimated
  ``T_desired_current`` as ``tx_m ty_m tz_m`` and the rotation vector ``rx_deg ry_deg rz_deg``
  (empty where not estimated); ``latency_ms`` the processing of the frame without decoding.
* ``summary.json`` — strict JSON (NaN and infinities written as ``null``).
* ``screw.png``, ``pose.png`` — the screw and the estimated pose error ``|t|``, ``θ`` over time
  (matplotlib, Agg backend), statuses other than ``tracking`` marked.
* ``overlay.png`` — a strip of up to :data:`STRIP_TILES` left images spread over the run, the
  tracked segments drawn in colour with their line numbers, frame and status written.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from stereovs import jsonio
from stereovs.errors import ConfigError
from stereovs.vision.stream_track import FrameResult, pose_columns

__all__ = ["COLUMNS", "ROBOT_COLUMNS", "FramesWriter", "write_summary", "plot_run", "OverlayStrip",
           "STRIP_TILES"]

COLUMNS = ("frame", "time_s", "status", "n_lines", "vx", "vy", "vz", "wx_deg", "wy_deg", "wz_deg", "latency_ms",
           "tx_m", "ty_m", "tz_m", "rx_deg", "ry_deg", "rz_deg", "task_norm", "quality", "reason")
ROBOT_COLUMNS = ("safety", "sent_vx", "sent_vy", "sent_vz", "sent_wx_deg", "sent_wy_deg", "sent_wz_deg")
STRIP_TILES = 8


def _num(x, digits: int = 9) -> str:
    x = float(x)
    return "" if not math.isfinite(x) else f"{x:.{digits}g}"


class FramesWriter:
    """``frames.csv`` written row by row (flushed), see the module doc."""

    def __init__(self, path, robot: bool = False):
        self.path = Path(path)
        self.robot = robot
        try:
            self._fh = self.path.open("w", newline="", encoding="utf-8")
        except OSError as exc:
            raise ConfigError(f"{path}: cannot write ({exc.strerror or exc})") from None
        self._w = csv.writer(self._fh)
        self._w.writerow(COLUMNS + (ROBOT_COLUMNS if robot else ()))
        self._fh.flush()
        self.rows = 0

    def write(self, r: FrameResult, decision=None) -> None:
        tw = r.twist
        row = [r.index, _num(r.time_s), r.status, r.n_lines, *(_num(x) for x in tw[:3]),
               *(_num(np.degrees(x)) for x in tw[3:]), _num(r.latency_ms, 5),
               *(_num(x) for x in pose_columns(r.T_des_cur)), _num(r.task_norm), _num(r.quality, 4), r.reason]
        if self.robot:
            if decision is None:
                row += ["", *([""] * 6)]
            else:
                c = decision.command
                row += [str(decision.outcome), *(_num(x) for x in c[:3]), *(_num(np.degrees(x)) for x in c[3:])]
        self._w.writerow(row)
        self._fh.flush()
        self.rows += 1

    def close(self) -> None:
        if not self._fh.closed:
            self._fh.close()


def write_summary(path, summary: dict) -> None:
    """``summary.json``: strict JSON (:func:`stereovs.jsonio.dumps`, non-finite numbers as ``null``)."""
    Path(path).write_text(jsonio.dumps(summary, indent=1) + "\n", encoding="utf-8")


def plot_run(out_dir, results: list[FrameResult]) -> list[Path]:
    """``screw.png`` and ``pose.png`` of a run; returns the paths written."""
    from stereovs.sim.figures import pyplot_agg

    plt = pyplot_agg()
    out = Path(out_dir)
    if not results:
        return []
    t = np.array([r.time_s for r in results])
    tw = np.array([r.twist for r in results])
    other = np.array([r.status != "tracking" for r in results])
    paths = []
    fig, ax = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    for k, name in enumerate(("vx", "vy", "vz")):
        ax[0].plot(t, tw[:, k], label=name)
    for k, name in enumerate(("wx", "wy", "wz")):
        ax[1].plot(t, np.degrees(tw[:, 3 + k]), label=name)
    ax[0].set_ylabel("V (m/s)")
    ax[1].set_ylabel("Ω (deg/s)")
    for a in ax:
        a.legend(loc="upper right", fontsize=8, ncol=3)
    paths.append(_finish(plt, fig, ax, t[other], "velocity screw (rig frame); grey: frames not tracking", out / "screw.png"))
    cols = np.array([pose_columns(r.T_des_cur) for r in results])
    tn = np.linalg.norm(cols[:, :3], axis=1) * 1e3
    th = np.linalg.norm(cols[:, 3:], axis=1)
    fig, ax = plt.subplots(2, 1, figsize=(8, 5.5), sharex=True)
    ax[0].plot(t, tn, ".-")
    ax[1].plot(t, th, ".-")
    ax[0].set_ylabel("|t| (mm)")
    ax[1].set_ylabel("θ (deg)")
    for a in ax:
        if np.any(np.isfinite(a.lines[0].get_ydata()) & (a.lines[0].get_ydata() > 0)):
            a.set_yscale("log")
    paths.append(_finish(plt, fig, ax, t[other], "estimated T_desired_current (the error the law drives to zero)",
                         out / "pose.png"))
    return paths


def _finish(plt, fig, ax, marks, title: str, path: Path) -> Path:
    """Time axis label, grid, a grey line at each frame not tracking, title; save and close."""
    ax[-1].set_xlabel("time (s)")
    for a in ax:
        a.grid(alpha=0.3)
        for x in marks:
            a.axvline(x, color="0.8", lw=0.8, zorder=0)
    ax[0].set_title(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


_COLOURS = [(0, 200, 255), (0, 255, 0), (255, 128, 0), (255, 0, 255), (0, 255, 255), (128, 128, 255), (255, 255, 0),
            (0, 128, 255)]


class OverlayStrip:
    """Keeps up to ``tiles`` annotated left images spread over the run (the stride doubles when full)."""

    def __init__(self, tiles: int = STRIP_TILES, tile_width: int = 320):
        self.tiles = int(tiles)
        self.tile_width = int(tile_width)
        self.stride = 1
        self.kept: list[np.ndarray] = []
        self._seen = 0

    def add(self, left, r: FrameResult) -> None:
        if left is None:
            return
        if self._seen % self.stride == 0:
            self.kept.append(self._tile(left, r))
            if len(self.kept) > self.tiles:
                self.kept = self.kept[::2]
                self.stride *= 2
        self._seen += 1

    def _tile(self, left, r: FrameResult) -> np.ndarray:
        import cv2

        from stereovs.vision.grey import grey

        img = cv2.cvtColor(grey(left), cv2.COLOR_GRAY2BGR)
        H, W = img.shape[:2]
        if r.segments_left is not None:
            for i, seg in enumerate(r.segments_left):
                if not np.all(np.isfinite(seg)):
                    continue
                c = _COLOURS[i % len(_COLOURS)]
                p, q = (tuple(int(round(x)) for x in e) for e in seg)
                cv2.line(img, p, q, c, 2, cv2.LINE_AA)
                m = tuple(int(round(x)) for x in seg.mean(0))
                cv2.putText(img, str(i), m, cv2.FONT_HERSHEY_SIMPLEX, 0.5 * max(1.0, W / 640), c, 1, cv2.LINE_AA)
        s = self.tile_width / W
        img = cv2.resize(img, (self.tile_width, max(1, int(round(H * s)))), interpolation=cv2.INTER_AREA)
        colour = (0, 255, 0) if r.status == "tracking" else (0, 200, 255) if r.status == "recovered" else (0, 0, 255)
        cv2.putText(img, f"#{r.index} {r.status} {r.n_lines} lines", (5, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, colour, 1,
                    cv2.LINE_AA)
        return img

    def write(self, path) -> Path | None:
        import cv2

        if not self.kept:
            return None
        h = max(t.shape[0] for t in self.kept)
        row = [np.pad(t, ((0, h - t.shape[0]), (0, 2), (0, 0))) for t in self.kept]
        strip = np.concatenate(row, axis=1)
        if not cv2.imwrite(str(path), strip):
            raise ConfigError(f"{path}: cannot write the overlay image")
        return Path(path)
