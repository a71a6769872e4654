"""Where fdi keeps what it builds once per machine (standard library only)."""

import os
from pathlib import Path

__all__ = ["cache_dir"]


def cache_dir(name):
    """``$FDI_CACHE_DIR/<name>``, else ``$XDG_CACHE_HOME/fdi/<name>``, else ``~/.cache/fdi/<name>`` (not created)."""
    base = os.environ.get("FDI_CACHE_DIR") or os.path.join(os.environ.get("XDG_CACHE_HOME") or
                                                           os.path.join(Path.home(), ".cache"), "fdi")
    return Path(base) / name
