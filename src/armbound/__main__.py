"""``python -m armbound``: the command line (:func:`armbound.cli.main`)."""

import sys

from .cli import main

sys.exit(main())
