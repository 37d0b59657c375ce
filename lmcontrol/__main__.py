"""``python -m lmcontrol``: the same program as the ``lmcontrol`` command."""

import sys

from .apps.cli import main

if __name__ == "__main__":
    sys.exit(main())
