"""``python3 -m volcone ...``: the same as the ``volcone`` command."""
import sys

from .cli import main

sys.exit(main())
