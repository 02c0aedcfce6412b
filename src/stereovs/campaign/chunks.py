"""Chunks of a campaign: the per-run columns, the work of one chunk, and the chunk files.

A *chunk* is a contiguous range of run indices of one law, simulated by one call of
:func:`stereovs.sim.engine.simulate` (``record=False``) with at most ``batch_runs`` runs
computed at once: a chunk of more runs streams them through the batch, each finished run
handing its slot to the next (continuous batching, where the measurer and the plant allow it;
else the whole chunk in lockstep). Chunk boundaries are
multiples of ``chunk_runs``. Each finished chunk is written atomically to
``OUT/chunks/<law>/runs-<start>-<stop>.npz`` (a uniquely named temporary file in the same
folder, then ``os.replace``) together with the run fingerprint; :func:`stored_chunks` reads
back every chunk whose fingerprint matches, and :func:`plan` cuts the runs not on disk.

Column units are in the names (``_deg``, ``_m``); ``start_axis_*`` are the components of a
unit vector and ``final_task_norm`` is in the law's task unit.
"""

from __future__ import annotations

import os
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stereovs.campaign import sampling
from stereovs.campaign.spec import CampaignSpec
from stereovs.campaign.stats import outcome

#: per-run columns of a chunk, in the order of ``runs.csv`` (after ``law``)
FLOAT_COLUMNS = (
    "start_rotation_deg", "start_axis_x", "start_axis_y", "start_axis_z", "start_translation_m",
    "start_tx_m", "start_ty_m", "start_tz_m",
    "initial_obj_x_m", "initial_obj_y_m", "initial_obj_z_m", "initial_obj_rx_deg", "initial_obj_ry_deg", "initial_obj_rz_deg",
    "initial_rotation_error_deg", "initial_translation_error_m",
    "final_rotation_error_deg", "final_translation_error_m", "final_task_norm", "path_length_m",
)
COLUMNS = ("run", "outcome", "status", "reached_goal", "iterations", "attempts") + FLOAT_COLUMNS


@dataclass(frozen=True)
class Chunk:
    """Runs ``start … stop − 1`` of ``law``."""

    law: str
    start: int
    stop: int

    @property
    def n(self) -> int:
        return self.stop - self.start

    @property
    def label(self) -> str:
        return f"{self.law}[{self.start}:{self.stop}]"


# --- the work of one chunk (top level: picklable for spawn and Dask) ------------------------
def run_chunk(spec: CampaignSpec, law: str, start: int, stop: int) -> dict[str, np.ndarray]:
    """Sample the starts of runs ``start … stop − 1`` of ``law`` and simulate them, at most
    ``spec.batch_runs`` at once."""
    from stereovs.geometry import so3
    from stereovs.sim import engine

    case = spec.case(law)
    sc = case.scenario()
    ids = np.arange(start, stop, dtype=np.int64)
    B = ids.size
    st = sampling.sample_starts(sc, spec.start, case.rotation_center_m, spec.seed, ids)
    ok = st.found
    cols: dict[str, np.ndarray] = {
        "run": ids,
        "attempts": st.attempts.astype(np.int64),
        "start_rotation_deg": st.rotation_deg,
        "start_axis_x": st.axis[:, 0], "start_axis_y": st.axis[:, 1], "start_axis_z": st.axis[:, 2],
        "start_translation_m": st.translation_m,
        "start_tx_m": st.translation[:, 0], "start_ty_m": st.translation[:, 1], "start_tz_m": st.translation[:, 2],
    }
    T = st.T_rig_obj_initial
    rv = np.degrees(so3.log(T[:, :3, :3]))
    for j, ax in enumerate("xyz"):
        cols[f"initial_obj_{ax}_m"] = T[:, j, 3].copy()
        cols[f"initial_obj_r{ax}_deg"] = rv[:, j].copy()
    status = np.full(B, "no_start", dtype="<U32")
    reached = np.zeros(B, bool)
    iters = np.zeros(B, np.int64)
    res_cols = {k: np.full(B, np.nan) for k in (
        "initial_rotation_error_deg", "initial_translation_error_m", "final_rotation_error_deg",
        "final_translation_error_m", "final_task_norm", "path_length_m")}
    if ok.any():
        res = engine.simulate(sc, T[ok], run_ids=ids[ok], record=False, batch=spec.batch_runs)
        status[ok] = np.asarray(res.status).astype(str)
        reached[ok] = res.reached_goal
        iters[ok] = res.iterations
        for key in res_cols:
            res_cols[key][ok] = getattr(res, key)
    cols.update(res_cols)
    cols["status"] = status
    cols["reached_goal"] = reached
    cols["iterations"] = iters
    oc = outcome(status, reached)
    cols["outcome"] = np.where(ok, oc, "no_start").astype("<U32")
    return {k: np.asarray(cols[k]) for k in COLUMNS}


# --- chunk files ------------------------------------------------------------------------------
_CHUNK_RE = re.compile(r"^runs-(\d+)-(\d+)\.npz$")


def _law_dir(out: Path, law: str) -> Path:
    return out / "chunks" / re.sub(r"[^A-Za-z0-9_.-]", "_", law)


def chunk_path(out: Path, chunk: Chunk) -> Path:
    return _law_dir(out, chunk.law) / f"runs-{chunk.start:08d}-{chunk.stop:08d}.npz"


def write_chunk(out: Path, chunk: Chunk, cols: dict, fingerprint: str) -> Path:
    """Write a chunk atomically (temporary file in the same folder, then ``os.replace``)."""
    path = chunk_path(out, chunk)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez(f, __fingerprint__=np.array(fingerprint), __law__=np.array(chunk.law), **cols)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_chunk(path: Path, law: str, fingerprint: str) -> tuple[Chunk, dict] | None:
    """A stored chunk if it is complete and belongs to this campaign, else None."""
    m = _CHUNK_RE.match(path.name)
    if not m:
        return None
    chunk = Chunk(law, int(m.group(1)), int(m.group(2)))
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["__fingerprint__"]) != fingerprint or str(z["__law__"]) != law:
                return None
            cols = {k: z[k] for k in COLUMNS}
    except Exception:  # unreadable or partial file: recompute it
        return None
    if not np.array_equal(cols["run"], np.arange(chunk.start, chunk.stop)) or any(len(v) != chunk.n for v in cols.values()):
        return None
    return chunk, cols


def stored_chunks(out: Path, spec: CampaignSpec, fp: str) -> dict[str, list[tuple[Chunk, dict]]]:
    """Valid stored chunks of each law of ``spec`` (those carrying the run fingerprint ``fp``)."""
    found: dict[str, list] = {}
    for law in spec.laws:
        d = _law_dir(out, law)
        items = []
        if d.is_dir():
            for p in sorted(d.iterdir()):
                got = read_chunk(p, law, fp)
                if got is not None:
                    items.append(got)
        found[law] = items
    return found


def plan(spec: CampaignSpec, stored: dict[str, list[tuple[Chunk, dict]]]) -> list[Chunk]:
    """Chunks still to compute: the runs ``0 … runs − 1`` of each law not covered on disk,
    cut at multiples of ``chunk_runs``."""
    todo = []
    for law in spec.laws:
        covered = np.zeros(spec.runs, bool)
        for ch, _ in stored.get(law, []):
            covered[ch.start:min(ch.stop, spec.runs)] = True
        i = 0
        while i < spec.runs:
            if covered[i]:
                i += 1
                continue
            j = i
            while j < spec.runs and not covered[j]:
                j += 1
            a = i
            while a < j:
                b = min(j, (a // spec.chunk_runs + 1) * spec.chunk_runs)
                todo.append(Chunk(law, a, b))
                a = b
            i = j
    return todo


def collect(spec: CampaignSpec, stored: dict[str, list[tuple[Chunk, dict]]]) -> dict[str, dict[str, np.ndarray]]:
    """Per-law columns of runs ``0 … runs − 1`` found on disk, sorted by run, each run once."""
    out = {}
    for law in spec.laws:
        parts = [cols for _, cols in stored.get(law, [])]
        if not parts:
            out[law] = {k: _empty(k) for k in COLUMNS}
            continue
        cat = {k: np.concatenate([p[k] for p in parts]) for k in COLUMNS}
        run = cat["run"]
        keep = run < spec.runs
        _, first = np.unique(run[keep], return_index=True)
        idx = np.flatnonzero(keep)[first]
        out[law] = {k: v[idx] for k, v in cat.items()}
    return out


def _empty(key: str) -> np.ndarray:
    if key in FLOAT_COLUMNS:
        return np.zeros(0)
    if key in ("outcome", "status"):
        return np.zeros(0, dtype="<U32")
    if key == "reached_goal":
        return np.zeros(0, bool)
    return np.zeros(0, np.int64)


