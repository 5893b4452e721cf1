"""Run heavy work in a child process so that Ctrl-C and SIGTERM stop it within a moment.

A Python signal handler runs only between bytecodes of the main thread, so a stage busy inside a C
extension (a sparse factorisation, OpenCascade, a decimator) would ignore Ctrl-C until the call
returns. :func:`call_in_child` forks a child that does the work while the parent only waits, polling
every 0.1 s; on KeyboardInterrupt or :class:`Terminated` the parent kills the child (SIGTERM, then
SIGKILL), lets the caller clean up what the child left, and re-raises. The child ignores SIGINT (the
terminal sends it to the whole process group; the parent decides) and dies at once on SIGTERM.

A :class:`~pipeline.errors.DevfabError` raised in the child is raised again in the parent as it was
(its message and exit code are the user's); anything else becomes a :class:`ChildError` carrying the
child's traceback for the internal-error log.
"""

from __future__ import annotations

import multiprocessing
import pickle
import signal
import threading
import time
import traceback
from typing import Any, Callable

from pipeline.errors import DevfabError


class Terminated(BaseException):
    """SIGTERM (or SIGHUP) arrived: stop like Ctrl-C, but exit with 128 + the signal number."""

    def __init__(self, signum: int = signal.SIGTERM):
        super().__init__(signum)
        self.signum = signum


class ChildError(RuntimeError):
    """The child raised an unexpected exception; ``child_traceback`` is its formatted traceback."""

    def __init__(self, message: str, child_traceback: str):
        super().__init__(message)
        self.child_traceback = child_traceback


def raise_terminated(signum, frame) -> None:
    """Signal handler: turn SIGTERM / SIGHUP into :class:`Terminated` in the main thread."""
    raise Terminated(signum)


def install_termination_handlers() -> dict:
    """SIGTERM and SIGHUP raise :class:`Terminated` (Ctrl-C already raises KeyboardInterrupt); only
    from the main thread (where Python runs signal handlers). Returns the handlers it replaced, for
    :func:`restore_handlers`."""
    if threading.current_thread() is not threading.main_thread():
        return {}
    return {sig: signal.signal(sig, raise_terminated) for sig in (signal.SIGTERM, signal.SIGHUP)}


def restore_handlers(old: dict) -> None:
    """Put back the signal handlers :func:`install_termination_handlers` replaced."""
    for sig, handler in old.items():
        signal.signal(sig, handler)


def _child_main(conn, fn: Callable[..., Any], args: tuple) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGHUP, signal.SIG_DFL)
    try:
        result = fn(*args)
        conn.send(("ok", result))
    except BaseException as exc:  # report everything to the parent, which decides what it means
        tb = traceback.format_exc()
        try:
            payload = ("error", pickle.dumps(exc), tb)
            pickle.loads(payload[1])
        except Exception:
            payload = ("error", None, tb)
        conn.send(payload)
    finally:
        conn.close()


def stop_child(proc, grace: float = 2.0) -> None:
    """SIGTERM, then SIGKILL after ``grace`` seconds; waits until the child is gone."""
    if proc.is_alive():
        proc.terminate()
        proc.join(grace)
    if proc.is_alive():
        proc.kill()
        proc.join()


def call_in_child(fn: Callable[..., Any], *args: Any, on_stop: Callable[[int], None] | None = None,
                  idle: Callable[[], bool] | None = None, idle_after: float = 2.0) -> Any:
    """``fn(*args)`` computed in a forked child; its (picklable) result is returned.

    ``on_stop(pid)`` is called after the child was stopped by a signal or died, so the caller can
    remove what it left (e.g. cache temporary folders named after the child's pid). ``idle()``, if
    given, is called again and again in the parent while the child has been working for at least
    ``idle_after`` seconds and has not answered: one short piece of work per call (the pipe is polled
    between calls, so the answer waits at most one piece), returning False once it has none left. It
    runs in the parent's main thread: no thread exists at the next fork, and Ctrl-C stops it like the
    waiting."""
    ctx = multiprocessing.get_context("fork")
    parent_end, child_end = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child_main, args=(child_end, fn, args), daemon=True)
    proc.start()
    child_end.close()
    message = None
    started, more = time.monotonic(), idle is not None
    try:
        while message is None:
            busy = more and time.monotonic() - started >= idle_after
            if parent_end.poll(0.0 if busy else 0.1):
                try:
                    message = parent_end.recv()
                except EOFError:
                    break
            elif not proc.is_alive() and not parent_end.poll(0):
                break
            elif busy:
                more = bool(idle())
        proc.join()
    except BaseException:
        stop_child(proc)
        if on_stop is not None:
            on_stop(proc.pid)
        raise
    finally:
        parent_end.close()
    if message is None:
        if on_stop is not None:
            on_stop(proc.pid)
        code = proc.exitcode
        how = f"was killed by signal {-code}" if code is not None and code < 0 else f"exited with code {code}"
        if code == -signal.SIGKILL:
            how += " (out of memory?)"
        raise ChildError(f"the stage process {how} before it finished", "")
    if message[0] == "ok":
        return message[1]
    _, blob, tb = message
    exc = pickle.loads(blob) if blob is not None else None
    if isinstance(exc, DevfabError):
        raise exc
    if isinstance(exc, KeyboardInterrupt):
        raise KeyboardInterrupt
    what = f"{type(exc).__name__}: {exc}" if exc is not None else tb.strip().splitlines()[-1]
    raise ChildError(what, tb)

