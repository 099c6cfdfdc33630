"""Subcommands of the ``torchmotion`` command, one module each (see :mod:`torchmotion.cli`)."""
