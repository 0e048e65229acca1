"""Sub-commands of the ``beliefloc`` CLI (see :mod:`beliefloc_gym.cli`)."""
