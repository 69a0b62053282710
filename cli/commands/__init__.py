"""One module per subcommand of bin/chutescope: add_parser(sub) and the command itself."""
