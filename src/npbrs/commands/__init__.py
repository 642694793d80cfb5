"""One module per ``npbrs`` subcommand: ``HELP``, ``add_arguments(parser)``, ``run(args)``.

Command modules parse and validate arguments, call the library (`npbrs.experiments` and
friends) and print; the work itself lives in the library so notebooks can call it too.
"""
