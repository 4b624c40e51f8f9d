"""``python -m world_sim`` is ``boxpush world``."""

import sys

from fleet.cli import main

if __name__ == "__main__":
    sys.exit(main(["world", *sys.argv[1:]]))
