"""The CLI's subcommands that drive models, planning and closed loops."""
