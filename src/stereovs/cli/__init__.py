"""Command-line interface. Each module ``stereovs.cli.<name>`` that defines
``register(subparsers)`` adds one sub-command; :mod:`stereovs.cli.main` discovers them."""
