"""The ``camfit`` command line (one module per subcommand)."""
