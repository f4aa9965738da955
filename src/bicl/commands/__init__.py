"""CLI sub-commands; see ``bicl.cli``."""
