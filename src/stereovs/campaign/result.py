"""The result of a campaign: what :func:`stereovs.campaign.runner.run_campaign` did.

Its own module so that the runner (which computes it) and the report (which writes it) both
import it and neither imports the other.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from stereovs.campaign.spec import CampaignSpec

__all__ = ["CampaignResult"]


@dataclass
class CampaignResult:
    """What :func:`run_campaign` did: per-law columns (runs on disk, sorted by run), failures,
    runs missing, and how the chunks were obtained."""

    spec: CampaignSpec
    out: Path
    columns: dict[str, dict[str, np.ndarray]]
    failed_chunks: list[dict] = field(default_factory=list)
    retried_chunks: list[dict] = field(default_factory=list)
    chunks_total: int = 0
    chunks_resumed: int = 0
    chunks_computed: int = 0
    run_steps_computed: int = 0
    elapsed_s: float = 0.0
    engine: dict = field(default_factory=dict)
    summary: dict | None = None

    @property
    def runs_missing(self) -> int:
        """Runs of the campaign not on disk (failed chunks, or removed by someone else)."""
        if not self.columns:
            return self.spec.runs * len(self.spec.laws)
        return sum(self.spec.runs - int(self.columns[law]["run"].size) for law in self.spec.laws)

    @property
    def complete(self) -> bool:
        return not self.failed_chunks and self.runs_missing == 0

    @property
    def run_steps_per_s(self) -> float:
        return self.run_steps_computed / self.elapsed_s if self.elapsed_s > 0 else float("nan")
