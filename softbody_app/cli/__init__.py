"""The ``softbody`` command line: one module per subcommand."""
