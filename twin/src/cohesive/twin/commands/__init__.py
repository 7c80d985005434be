"""The twin's subcommands of ``cohesive``: each module has ``add_arguments`` and ``run``."""
