"""``python -m sb3_driqn``: the ``sb3-driqn`` command (see :mod:`sb3_driqn.cli`)."""

import sys

from sb3_driqn.cli import main

if __name__ == "__main__":
    sys.exit(main())
