"""CLI subcommands, one module each: `register(subparsers)` adds the parser and sets
`func(args) -> int` as its default. cli.py lists them in COMMANDS."""
