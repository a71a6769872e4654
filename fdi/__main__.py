"""``python -m fdi``: the ``fdi`` command."""
import sys

from .cli import main

sys.exit(main())
