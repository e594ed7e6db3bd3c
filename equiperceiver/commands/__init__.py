"""CLI subcommands; see :mod:`equiperceiver.cli`."""
