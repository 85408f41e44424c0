"""One module per ``geoadapt`` subcommand: ``add_arguments(parser)`` and ``run(args) -> int``."""
