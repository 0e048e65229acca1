"""Neural localizers (torch): the paper's network and a network that generalizes to unseen maps.

Importing this package imports torch; ``import localizers`` does not (the registry imports
``localizers.neural`` only when ``make("neural")`` is called).

* :class:`NeuralLocalizer` — ``localizers.make("neural", checkpoint="paper-10x10" | "general" | path)``
* :mod:`.models` — ``PaperNet`` (DESIGN §6, true map input) and ``PolarNet`` (generalizing)
* :mod:`.training` — ``train_paper`` / ``train_polar`` (``beliefloc train``)
* :mod:`.checkpoint` — single-file checkpoints read with ``weights_only=True``
"""

from .checkpoint import load_checkpoint, load_model, save_checkpoint, shipped_names
from .localizer import NeuralLocalizer

__all__ = ["NeuralLocalizer", "load_checkpoint", "load_model", "save_checkpoint", "shipped_names"]
