"""``python -m world_sim`` is ``boxpush world`` (without the fleet's command line)."""

import sys

from protocol.session import role_main

from .node import add_arguments, run

if __name__ == "__main__":
    sys.exit(role_main("python -m world_sim", add_arguments, run))
