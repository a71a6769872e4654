"""``python -m fdi``: the ``fdi`` command."""
import sys

from ._startup import starting

with starting():
    from .cli import main

sys.exit(main())
