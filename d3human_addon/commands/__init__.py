"""Subcommands of the `d3human` command line (see cli.py for the module contract)."""
