"""The `asrl` command line as a package of command files (one per command group); the app
is composed in `asrl_cli.commands.app`. Command bodies parse options and call the library."""
