"""Ctrl-C through native solvers: a SIGINT that arrives inside CasADi is never lost.

CasADi's Python bindings run Python's SIGINT handler from inside C++ and then swallow the KeyboardInterrupt
it raises: IPOPT stops at once and reports ``NonIpopt_Exception_Thrown`` (an ``Opti`` raises RuntimeError),
fatrop ignores it and runs to its own end, and some steps of building an NLP drop it as well. Code that
treats a failed solve as "try the next solver" then carries on, and the command ends seconds later with
"infeasible" instead of being interrupted. :func:`interruptible` wraps such native calls: it notes every
SIGINT that comes while they run and raises :class:`KeyboardInterrupt` when they return (whatever they
returned or raised), so the command stops with the interruption as soon as control is back in Python.
What CasADi prints about the interruption it swallowed (``KeyboardInterrupt``, IPOPT's
``WARNING("KeyboardInterruptException")``) goes through ``sys.stderr`` and is dropped: the caller reports
the interruption once.

A native call can also run for a second or more without giving Python control back (building an NLP:
``casadi.nlpsol`` derives the Hessian in C++; a fatrop solve). A command that has nothing to save on Ctrl-C
(the CLI's, inside :func:`exit_promptly`) then does not wait for it: CasADi releases the GIL in such calls,
so a watchdog thread woken by the signal itself (``signal.set_wakeup_fd``) sees that the block has not
returned ``GRACE`` seconds after the SIGINT, removes the temporary files registered with :func:`track`,
prints the message and ends the process with the exit code. Without :func:`exit_promptly` (a library user,
``poppy-ctrl demo`` which writes its index on Ctrl-C) nothing is ended: the interruption is raised when the
call returns.

An import cannot be interrupted safely either. A KeyboardInterrupt raised while a native extension module
initialises (ProxSuite's, for one) aborts the process (SIGABRT); one that unwinds through an extension's
``PyRun_String`` leaves CPython's "unhandled KeyboardInterrupt" flag set, so that the interpreter, after
the command has printed its message and returned 130, ends itself by SIGINT anyway. Inside
:func:`exit_promptly` a SIGINT that lands inside an import therefore ends the process at once, the way the
watchdog does, instead of raising into the import.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path

GRACE = 0.25  # [s] a native call that has not returned this long after SIGINT ends the process (if enabled)

_prompt_exit: tuple[int, str] | None = None  # (exit code, message) set by exit_promptly
_temp_files: set[str] = set()
_depth = 0  # nesting of interruptible blocks (only the outermost runs the watchdog)


@contextlib.contextmanager
def exit_promptly(code: int, message: str) -> Iterator[None]:
    """Inside this block, a SIGINT that a native call inside :func:`interruptible` holds up for more than
    ``GRACE`` seconds ends the process with ``code`` after writing ``message`` (one line) on stderr."""
    global _prompt_exit
    before = _prompt_exit
    handler = None
    try:  # set up inside the try: a SIGINT at any moment of it leaves nothing behind
        _prompt_exit = (int(code), message.rstrip("\n") + "\n")
        if threading.current_thread() is threading.main_thread():
            handler = signal.getsignal(signal.SIGINT)
            if callable(handler):
                signal.signal(signal.SIGINT, _import_safe(handler, *_prompt_exit))
        yield
    finally:
        _prompt_exit = before
        if callable(handler):
            signal.signal(signal.SIGINT, handler)


def _inside_import(frame) -> bool:
    """Whether the interrupted Python frame runs (directly or through native code) inside an import."""
    while frame is not None:
        if frame.f_code.co_filename.startswith("<frozen importlib._bootstrap"):
            return True
        frame = frame.f_back
    return False


def _import_safe(handler, code: int, message: str):
    """A SIGINT handler: ``handler`` as before, except inside an import, where the process ends at once."""

    def on_sigint(signum, frame):
        if _inside_import(frame):
            _end_process(code, message.encode())
        handler(signum, frame)

    return on_sigint


def _end_process(code: int, message: bytes) -> None:
    """Remove the registered temporary files, write ``message`` and end the process without unwinding."""
    for path in list(_temp_files):
        with contextlib.suppress(OSError):
            os.unlink(path)
    with contextlib.suppress(OSError):
        os.write(2, message)
    os._exit(code)


def track(path: str | Path) -> None:
    """Register a temporary file that a prompt exit must remove."""
    _temp_files.add(str(path))


def untrack(path: str | Path) -> None:
    _temp_files.discard(str(path))


class _Watchdog:
    """A thread woken by the C-level signal handler (through the wakeup fd), not by the Python handler.

    :meth:`stop` undoes whatever part of :meth:`start` was done (also after a failed start).
    """

    NAME = "poppy-ctrl interrupt watchdog"

    def __init__(self, code: int, message: str):
        self.code, self.message = code, message.encode()
        self._sig_r, self._sig_w = os.pipe()
        os.set_blocking(self._sig_w, False)  # set_wakeup_fd needs a non-blocking fd
        self._stop_r, self._stop_w = os.pipe()
        self._lock = threading.Lock()
        self._done = False
        self._previous_fd = -1  # the wakeup fd before start
        self._replaced = False  # whether start set the wakeup fd
        self._thread = threading.Thread(target=self._run, name=self.NAME, daemon=True)

    def start(self) -> None:
        self._previous_fd = signal.set_wakeup_fd(self._sig_w, warn_on_full_buffer=False)
        self._replaced = True
        self._thread.start()

    def _run(self) -> None:
        while True:
            ready, _, _ = select.select([self._sig_r, self._stop_r], [], [])
            if self._stop_r in ready:
                return
            data = os.read(self._sig_r, 512)
            if self._previous_fd >= 0:  # whoever had the wakeup fd before still hears of every signal
                with contextlib.suppress(OSError):
                    os.write(self._previous_fd, data)
            if signal.SIGINT not in data:
                continue
            ready, _, _ = select.select([self._stop_r], [], [], GRACE)
            if ready:  # the block returned in time: the interruption is raised there
                return
            with self._lock:
                if self._done:
                    return
                _end_process(self.code, self.message)

    def stop(self) -> None:
        with self._lock:
            self._done = True
        os.write(self._stop_w, b"x")
        if self._replaced:
            signal.set_wakeup_fd(self._previous_fd)
        if self._thread.ident is not None:  # started
            self._thread.join()
        for fd in (self._sig_r, self._sig_w, self._stop_r, self._stop_w):
            os.close(fd)


class _QuietAfterInterrupt:
    """``sys.stderr`` inside :func:`interruptible`: passes writes through until SIGINT is noted, then drops them."""

    def __init__(self, stream, interrupted):
        self._stream, self._interrupted = stream, interrupted

    def write(self, text):
        return len(text) if self._interrupted() else self._stream.write(text)

    def __getattr__(self, name):
        return getattr(self._stream, name)


@contextlib.contextmanager
def interruptible() -> Iterator[None]:
    """Run the block's native calls; if SIGINT came meanwhile, raise KeyboardInterrupt at the block's end.

    Only in the main thread (the only one Python runs signal handlers in) and only if SIGINT has a Python
    handler (not ignored, as in a background job started with SIGINT ignored): the handler still runs as
    before, this only remembers that it ran. Nested blocks each remember it.

    A SIGINT while the block is set up (``sys.stderr`` swapped, the watchdog started) or torn down is held
    until that is complete, then passed to the handler: it never leaves ``sys.stderr`` silenced, the
    handler replaced or the watchdog running.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.getsignal(signal.SIGINT)
    if not callable(previous):
        yield
        return
    global _depth
    hit = False
    live = False  # the block's body runs: a SIGINT goes to the previous handler at once
    held: list[tuple] = []  # a SIGINT during set-up or tear-down, passed on when that is complete

    def note(signum, frame):
        nonlocal hit
        hit = True
        if live:
            previous(signum, frame)  # Python's default raises KeyboardInterrupt (CasADi may swallow it)
        else:
            held.append((signum, frame))

    stderr = sys.stderr
    watchdog = None
    counted = False
    try:
        signal.signal(signal.SIGINT, note)
        sys.stderr = _QuietAfterInterrupt(stderr, lambda: hit)
        if _prompt_exit is not None and _depth == 0:
            watchdog = _Watchdog(*_prompt_exit)
            watchdog.start()
        _depth += 1
        counted = True
        live = True
        if held:
            signum, frame = held[-1]
            held.clear()
            previous(signum, frame)
        yield
    except KeyboardInterrupt:
        raise
    except BaseException:
        if hit:  # the solver's own failure report (or RuntimeError) stands for the interruption
            raise KeyboardInterrupt from None
        raise
    finally:
        live = False
        if counted:
            _depth -= 1
        if watchdog is not None:
            watchdog.stop()
        sys.stderr = stderr
        signal.signal(signal.SIGINT, previous)  # from here on a SIGINT finds everything restored
        if held:  # came during the tear-down
            signum, frame = held[-1]
            held.clear()
            previous(signum, frame)
    if hit:
        raise KeyboardInterrupt
