"""Moved to :mod:`experiments.sweep` (studies live apart from the library);
``python -m controllers.sweep`` still runs its CLI."""

import sys

if __name__ == "__main__":
    from experiments.sweep import main

    sys.exit(main(prog="python -m controllers.sweep"))
