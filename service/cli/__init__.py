"""The command line (`main`: `dexsafe` and its subcommands) and its figures (`plots`)."""
