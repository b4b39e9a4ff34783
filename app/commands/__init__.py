"""One module per `graspmap` subcommand; each defines `add_parser(subparsers)` and `run(args) -> int`."""
