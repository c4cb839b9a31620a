"""Moved to :mod:`experiments.reproduce` (studies live apart from the library);
``python -m controllers.reproduce`` still runs its CLI."""

import sys

if __name__ == "__main__":
    from experiments.reproduce import main

    sys.exit(main(prog="python -m controllers.reproduce"))
