"""Provenance of stored runs: a hash of the stereovs sources that compute them.

Stored chunks are reused only by the same code (:func:`code_hash`) and the same campaign
(:meth:`~stereovs.campaign.spec.CampaignSpec.fingerprint`).
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from stereovs.campaign.spec import CampaignSpec


@functools.lru_cache(maxsize=8)
def _sources_hash(extra: tuple[str, ...]) -> str:
    import stereovs

    root = Path(stereovs.__file__).resolve().parent
    h = hashlib.sha256(getattr(stereovs, "__version__", "").encode())
    for p in sorted(root.rglob("*.py")):
        rel = p.relative_to(root)
        top = rel.parts[0] if len(rel.parts) > 1 else ""
        if top in _OPTIONAL_PACKAGES and top not in extra or top == "cli":
            continue
        if rel.as_posix() in ("campaign/report.py", "campaign/stats.py"):
            continue
        h.update(rel.as_posix().encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:12]


#: sub-packages that compute runs only when a scenario uses them (robot plants, rendered images)
_OPTIONAL_PACKAGES = ("robot", "vision")


def code_hash(spec: CampaignSpec | None = None) -> str:
    """Hash of the stereovs sources that compute the runs of ``spec``: every module but the CLI
    and the campaign's statistics and report, plus ``robot/`` or ``vision/`` when a case uses a
    robot plant or another measurement mode than ideal lines. Stored chunks are reused only
    by the same code."""
    extra = set()
    for case in spec.cases if spec is not None else ():
        sc = case.scenario()
        if sc.robot.get("model", "none") != "none":
            extra.add("robot")
        if sc.measurement.get("mode", "lines") != "lines":
            extra.update(("robot", "vision"))
    return _sources_hash(tuple(sorted(extra)))
