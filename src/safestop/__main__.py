"""``python -m safestop``: the command line, as ``safestop``."""

from safestop.cli.main import main

main()
