"""CLI subcommands, one module each, discovered by rig.cli. Each module defines register(subparsers)."""
