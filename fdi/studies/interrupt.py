"""One Ctrl-C stops a study, even where an FMU swallows the KeyboardInterrupt (:func:`interrupt_guard`).

Its own module, light to import: ``fdi cosim`` needs it and not the campaign machinery.
"""

import _thread
import signal
import threading
import time
from contextlib import contextmanager

from ..fmi.master import CosimError

__all__ = ["interrupt_guard"]


class _Interrupt:
    """What :func:`interrupt_guard` yields: ``hit`` once Ctrl-C came; ``ack()`` once our code has it."""

    def __init__(self):
        self.hit = False
        self.acked = False
        self.stop = threading.Event()
        self.thread = None

    def ack(self):
        self.acked = True
        self.stop.set()

    def _repeat(self):
        while not self.stop.wait(0.2):
            _thread.interrupt_main()


@contextmanager
def interrupt_guard():
    """One Ctrl-C stops the work in the block, even where an FMU swallows the KeyboardInterrupt.

    A pythonfmu FMU runs its Python code inside the FMI call: a Ctrl-C that lands
    there is caught by the FMU (which then fails, or carries on), and the
    campaign of ``fdi validate`` would go on with the next scenario.  Inside the
    block, the first SIGINT sets ``hit`` and raises KeyboardInterrupt, and is
    raised again in the main thread every 0.2 s until :meth:`ack` (call it
    where the KeyboardInterrupt reaches your code) or the end of the block.
    A :class:`CosimError` seen while ``hit`` is the interrupt, not a failure: one that
    leaves the block is raised as KeyboardInterrupt.  Outside the main thread the block
    runs unguarded.
    """
    state = _Interrupt()
    if threading.current_thread() is not threading.main_thread():
        yield state
        return

    def handler(signum, frame):
        if state.acked:
            return
        if not state.hit:
            state.hit = True
            state.thread = threading.Thread(target=state._repeat, daemon=True, name="fdi-interrupt")
            state.thread.start()
        raise KeyboardInterrupt

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield state
    except CosimError:
        if state.hit:  # the Ctrl-C, caught by an FMU that then failed: not a failure of the work
            raise KeyboardInterrupt from None
        raise
    finally:
        state.ack()
        if state.thread is not None:
            state.thread.join(1.0)
        time.sleep(0)  # a repeat issued before ack() runs the (now silent) handler here, not after the restore
        signal.signal(signal.SIGINT, previous)
