"""The subcommands' argument parsers: one module per subcommand (its ``--help`` description is the module's
docstring), argparse and constants only, so that building the whole command line imports no library; each
parser runs the handler :data:`estimators.apps.cli.COMMANDS` names for it."""
