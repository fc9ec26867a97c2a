"""One module per accelgw subcommand; each exposes register(subparsers)."""
