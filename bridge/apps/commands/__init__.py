"""Subcommands of the `swarmcover` CLI; each module exposes `register(app)`."""
