"""fdi: fault detection and isolation for a three-wheel omnidirectional robot."""
from .design import *  # noqa: F401,F403
from .exceptions import *  # noqa: F401,F403
from .geometry import *  # noqa: F401,F403
from .model import *  # noqa: F401,F403

__version__ = "0.1.0"
from .evaluation import *  # noqa: F401,F403,E402
from .plants import *  # noqa: F401,F403,E402
from .simulation import *  # noqa: F401,F403,E402
