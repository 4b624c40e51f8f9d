"""``python -m coordinator`` is ``boxpush coordinator`` (without the fleet's command line)."""

import sys

from protocol.session import role_main

from .node import add_arguments, run

if __name__ == "__main__":
    sys.exit(role_main("python -m coordinator", add_arguments, run))
