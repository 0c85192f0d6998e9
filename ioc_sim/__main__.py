"""``python -m ioc_sim ARGS`` is ``heron sim-ioc ARGS``."""

import sys

from service.cli import main

sys.exit(main(["sim-ioc", *sys.argv[1:]]))
