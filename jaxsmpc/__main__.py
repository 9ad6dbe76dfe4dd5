import sys

from jaxsmpc.cli import main

sys.exit(main())
