"""fdi: fault detection and isolation for a three-wheel omnidirectional robot."""
from ._startup import begin as _begin

if __name__ == "fdi":  # the fdi command: a Ctrl-C while the modules load exits with one line (fdi/_startup.py)
    _begin()

__version__ = "0.1.0"

from .design import *  # noqa: F401,F403,E402
from .evaluation import *  # noqa: F401,F403,E402
from .exceptions import *  # noqa: F401,F403,E402
from .geometry import *  # noqa: F401,F403,E402
from .model import *  # noqa: F401,F403,E402
from .plants import *  # noqa: F401,F403,E402
from .simulation import *  # noqa: F401,F403,E402
