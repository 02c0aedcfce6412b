"""Visual features of straight lines and their interaction matrices (thesis §4.1).

One feature per module, each with ``feature``/``from_image_lines``, ``error`` and
``interaction`` (formulas in the module docstrings), batch-first, in the velocity convention
of ``docs/conventions.md`` (the rig's or camera's own screw ``(V, Ω)`` in its own frame):

* :mod:`~stereovs.features.line_rho_theta` — ``(ρ, θ)`` of the normalised image line
  (eq. 4.2, ViSP's form), with a plane ``(A, B, C, D)``, ``D ≠ 0``, through the 3D line;
* :mod:`~stereovs.features.line_plucker` — Chaumette's normalised image line ``L = w/Δ`` of a
  Plücker line (eq. 4.1);
* :mod:`~stereovs.features.line_stereo` — the thesis's stereo state vector
  ``s = K⁻ᵀ(R ŵ + t × R v̂)`` with observers, ``6 × 6`` of rank 4 per line (eq. 4.4);
* :mod:`~stereovs.features.stacking` — camera-to-rig twist transformation and stacking over
  the two cameras (Martinet & Cervera 2001), current / desired / mean matrix.
"""

from stereovs.features import line_plucker, line_rho_theta, line_stereo, stacking  # noqa: F401
from stereovs.features.line_plucker import interaction as line_plucker_interaction  # noqa: F401
from stereovs.features.line_rho_theta import interaction as line_rho_theta_interaction  # noqa: F401
from stereovs.features.line_rho_theta import plane_through_line  # noqa: F401
from stereovs.features.line_stereo import interaction as line_stereo_interaction  # noqa: F401

__all__ = [
    "line_plucker",
    "line_rho_theta",
    "line_stereo",
    "stacking",
    "line_plucker_interaction",
    "line_rho_theta_interaction",
    "line_stereo_interaction",
    "plane_through_line",
]
