"""Worker processes that follow their driver: they die with it (``kill -9`` leaves no orphans) and
a Ctrl-C stops a batch at once (pending work cancelled, workers ended, exit 130)."""

from __future__ import annotations

import os
import signal
import sys
import threading


def die_with_parent() -> None:
    """Make this (worker) process exit when its parent dies; idempotent."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            import signal

            libc = ctypes.CDLL(None, use_errno=True)
            PR_SET_PDEATHSIG = 1
            if libc.prctl(PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0:
                # the parent may have died before prctl took effect
                if os.getppid() != parent:
                    os._exit(1)
                return
        except (OSError, AttributeError):
            pass

    def watch() -> None:
        import time

        while True:
            if os.getppid() != parent:
                os._exit(1)
            time.sleep(1.0)

    threading.Thread(target=watch, name="parent-watchdog", daemon=True).start()


def ignore_sigint() -> None:
    """In a worker: leave Ctrl-C to the driver (which cancels the batch and ends the workers)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def stop_pool(pool) -> None:
    """Cancel a ``ProcessPoolExecutor``'s pending work and end its workers now."""
    procs = list(getattr(pool, "_processes", {}).values())  # no public handle on the workers
    pool.shutdown(wait=False, cancel_futures=True)
    for p in procs:
        if p.is_alive():
            p.terminate()
    for p in procs:
        p.join(timeout=5)


class InterruptFlag:
    """Remembers a Ctrl-C (SIGINT) while active, raising KeyboardInterrupt as usual.

    A SIGINT that arrives while a compiled kernel (numba, OpenCV) runs can surface as another
    exception (``SystemError``, an error of the kernel's caller); :meth:`check` turns any exception
    seen after a Ctrl-C back into ``KeyboardInterrupt``, so a batch stops instead of recording one
    more failed file. Only in the main thread (elsewhere it does nothing).
    """

    def __init__(self) -> None:
        self.hit = False
        self._old = None

    def _handler(self, signum, frame) -> None:
        self.hit = True
        raise KeyboardInterrupt

    def __enter__(self) -> InterruptFlag:
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def __exit__(self, *exc) -> None:
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
            self._old = None

    def check(self, exc: BaseException) -> None:
        """Raise KeyboardInterrupt (from ``exc``) when a Ctrl-C came."""
        if self.hit:
            raise KeyboardInterrupt from exc
