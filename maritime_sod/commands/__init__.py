"""CLI subcommands; see `maritime_sod.cli`."""
