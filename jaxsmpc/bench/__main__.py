"""`python -m jaxsmpc.bench ARGS` is `jaxsmpc bench ARGS`."""

import sys

from jaxsmpc.cli import main

sys.exit(main(["bench", *sys.argv[1:]]))
