"""``python -m coordinator`` is ``boxpush coordinator``."""

import sys

from fleet.cli import main

if __name__ == "__main__":
    sys.exit(main(["coordinator", *sys.argv[1:]]))
