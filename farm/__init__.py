"""The `farm` command line: thin subcommands over the library packages."""
