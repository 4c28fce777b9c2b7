"""One module per subcommand. Each exposes ``register(subparsers)`` that adds its parser and sets
``func`` (called with the parsed args, returns an exit status).

A module listed in :data:`COMMANDS` whose import fails is left out of ``easyrig --help`` so the help
lists only the subcommands that work.
"""

#: Subcommand modules in the order ``easyrig --help`` lists them.
COMMANDS = ("app", "rig", "reference", "pose", "track", "synth", "render")
