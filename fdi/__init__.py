"""fdi: fault detection and isolation for a three-wheel omnidirectional robot."""
from ._startup import starting as _starting

__version__ = "0.1.0"

with _starting():  # a Ctrl-C of the fdi command while these load: one line (fdi/_startup.py)
    from .design import *  # noqa: F401,F403
    from .evaluation import *  # noqa: F401,F403
    from .exceptions import *  # noqa: F401,F403
    from .geometry import *  # noqa: F401,F403
    from .model import *  # noqa: F401,F403
    from .plants import *  # noqa: F401,F403
    from .simulation import *  # noqa: F401,F403
