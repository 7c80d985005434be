"""The viewer's subcommands of ``cohesive``: each module has ``add_arguments`` and ``run``."""
