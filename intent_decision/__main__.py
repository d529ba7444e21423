"""``python -m intent_decision``: the ``intent-decision`` command line."""

import sys

from intent_decision.cli import main

if __name__ == "__main__":
    sys.exit(main())
