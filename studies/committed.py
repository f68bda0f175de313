"""The committed results of the slow studies (docs/data/*.json) that ``foamsim compare``
embeds beside its bound when they are of the current code."""
from __future__ import annotations

from pathlib import Path

from comparisons.bound.compare import CommittedStudies

DATA_DIR = Path(__file__).resolve().parents[1] / "docs" / "data"


def committed_studies(data_dir: Path = DATA_DIR) -> CommittedStudies:
    """The studies' files in ``data_dir`` and the plane-strain study's current source hash."""
    from .plane_strain_check import code_hash
    d = Path(data_dir)
    return CommittedStudies(discretisation=d / "discretisation_check.json",
                            uncertainty=d / "reference_uncertainty.json",
                            plane_strain=d / "plane_strain_check.json",
                            plane_strain_hash=code_hash())
