"""Subcommands of this module are registered by ``register``; filled in by its owner."""


def register(subparsers):
    """Add this module's subcommands to ``subparsers`` (none yet)."""
