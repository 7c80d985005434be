"""The agent's subcommands of ``cohesive``."""
