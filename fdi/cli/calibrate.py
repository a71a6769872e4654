"""``fdi calibrate``: placeholder replaced below."""
__all__ = ["register"]


def register(sub):
    return None
