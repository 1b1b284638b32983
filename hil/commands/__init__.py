"""One module per `hil` subcommand: each defines ``add_arguments(parser)`` and ``run(args) -> int``."""
