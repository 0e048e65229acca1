"""Markov (grid Bayes filter) localization.

* :class:`MarkovLocalizer` — the localizer (``localizers.make("markov", mode=..., ...)``);
* :mod:`.paper` — the report's baseline perception model (8 headings, 8 scan sections,
  binned Gaussian);
* :mod:`.beam` — the full per-beam model on a sub-cell lattice × K headings;
* :mod:`.motion` — the odometry motion update;
* :mod:`.model` — the state lattice and shared helpers;
* its one-shot and tracking measurements (for any localizer) are in
  :mod:`beliefloc_gym.evaluation.studies`.
"""

from .beam import BeamModel, auto_sigma
from .localizer import MarkovLocalizer
from .model import Lattice
from .motion import MotionModel
from .paper import PaperModel

__all__ = ["MarkovLocalizer", "BeamModel", "PaperModel", "MotionModel", "Lattice", "auto_sigma"]
