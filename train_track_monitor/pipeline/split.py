"""``estimate`` on two cores: the outputs in a second process.

The first process reads the bag and runs the streaming estimator (intake, DKF,
chainage, mapping, fusion, detection); the profile blocks it emits go through a
pipe to a process forked from it (so it imports nothing anew) that writes
profile.csv, truth.csv and the estimate bag, joins the ground truth and scores it
(``EstimateOutputs``). That process sees the very calls the one-process run makes,
in the same order (the truth of a batch, then the blocks it made), so every output
is the same bytes; ``OutputsProcess`` is ``EstimateOutputs``' interface for the
first process.

Errors: an exception in the second process comes back as itself (its type and
message; the first process raises it as the one-process run would have); a second
process that ends without a word (killed) is ``OutputsProcessDied``. Either way
the second process is reaped (no zombie), and on Ctrl-C both stop (both get the
signal), the second closing its files first.
"""
from __future__ import annotations

import os
import pickle
import resource
import signal
import sys
import time
from typing import TYPE_CHECKING

if TYPE_CHECKING:                    # multiprocessing is imported where a second process is made
    from multiprocessing.connection import Connection

AUTO_MIN_DURATION_S = 30.0      # 'auto': a recording shorter than this stays in one process
AUTO_MAX_LOAD_BELOW_CORES = 1.5  # 'auto': 2 only while the load average is this far below the cores
PIPE_BUFFER_BYTES = 4 << 20     # what may be in the pipe: the second process works in bursts (a CSV batch,
#                                 a scoring batch); the first goes on meanwhile (capped by net.core.wmem_max)


class OutputsProcessDied(RuntimeError):
    """The second process ended without reporting (killed, or out of memory)."""


def processes_for(setting: str | int, duration_s: float | None) -> int:
    """1 or 2: ``setting`` is 1, 2 or 'auto': 2 where this process may use >= 2 cores, the others'
    load leaves two of them free (1-minute load average <= cores - ``AUTO_MAX_LOAD_BELOW_CORES``:
    with one other busy process on 2 cores the three share two and the split loses; measured on
    the shared 2-core machine, 600 s: load ~1.1 wall 10.8 -> 11.5 s, load 5 24 -> 34 s) and the
    recording, by its metadata, lasts ``AUTO_MIN_DURATION_S`` or longer (unknown: 1)."""
    if setting in (1, "1"):
        return 1
    if setting in (2, "2"):
        if not hasattr(os, "fork"):
            raise ValueError("two processes need os.fork (not on this system): use --processes 1")
        return 2
    if setting != "auto":
        raise ValueError(f"processes must be 1, 2 or auto, got {setting!r}")
    if not hasattr(os, "fork"):                    # the second process is forked
        return 1
    try:
        cores = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):             # not Linux
        cores = os.cpu_count() or 1
    if cores < 2 or duration_s is None or duration_s < AUTO_MIN_DURATION_S:
        return 1
    try:
        busy = os.getloadavg()[0]
    except OSError:                                # no load average: take the core as free
        busy = 0.0
    return 2 if busy <= cores - AUTO_MAX_LOAD_BELOW_CORES else 1


def peak_rss_MB() -> float:
    """This process's peak resident set (the kernel's ru_maxrss, kB on Linux)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


class OutputsProcess:
    """An ``EstimateOutputs`` in a forked process: ``add``,
    ``add_truth``, ``inexact`` (what the second process has found so far), ``drain`` (wait
    until it has done all that was sent), ``finish``, ``abort``; after ``finish``, ``defects``,
    ``quality`` and ``peak_rss_MB`` (the second process's)."""

    def __init__(self, factory):
        """Forks the second process; ``start(*args)`` then makes ``factory(*args)`` (the
        ``EstimateOutputs``) there."""
        self.inexact: list[str] = []
        self.defects: list[dict] = []
        self.quality: list[dict] = []
        self.peak_rss_MB = 0.0
        from multiprocessing.connection import Pipe
        self._conn, child = Pipe(duplex=True)
        _buffer(self._conn, "SO_SNDBUF")
        _buffer(child, "SO_RCVBUF")
        sys.stdout.flush()
        sys.stderr.flush()
        self.pid = os.fork()
        if self.pid == 0:                                 # the second process
            code = 1
            try:
                self._conn.close()
                code = _serve(child, factory)
            finally:
                os._exit(code)
        child.close()

    # ------------------------------------------------------------ the calls
    def start(self, *args) -> "OutputsProcess":
        self._send(("start", args))
        return self

    def add(self, blocks) -> None:
        self._send(("add", blocks))

    def add_truth(self, x_m, left_m, right_m) -> None:
        if x_m.size:
            self._send(("truth", x_m, left_m, right_m))

    def drain(self) -> None:
        self._send(("drain",))
        self._wait_for("drained")

    def finish(self, est, run_in):
        """Closes the files (in the second process) and reaps it; ``EstimateOutputs.finish``'s result."""
        self._send(("finish", run_in))
        facts, truth_part, self.defects, self.quality = self._wait_for("finished")
        self._conn.close()
        self.peak_rss_MB = self._reap(timeout_s=30.0)[1].ru_maxrss / 1024
        return facts, truth_part

    def abort(self) -> None:
        """Stop the second process now (SIGTERM: it closes what it wrote, not the backlog in the
        pipe) and reap it."""
        if self.pid is None:
            return
        try:
            os.kill(self.pid, signal.SIGTERM)
        except ProcessLookupError:
            pass
        self._conn.close()
        self._reap(timeout_s=10.0)

    # ------------------------------------------------------------- internals
    def _send(self, msg: tuple) -> None:
        self._poll()
        try:
            self._conn.send_bytes(pickle.dumps(msg, protocol=pickle.HIGHEST_PROTOCOL))
        except OSError:                                   # it has gone: say why
            self._wait_for("never")

    def _poll(self) -> None:
        """What the second process said meanwhile (``inexact``, or an error: raised here)."""
        while self._conn.poll():
            self._take(self._recv())

    def _wait_for(self, kind: str):
        while True:
            msg = self._recv()
            if msg[0] == kind:
                return msg[1] if len(msg) == 2 else msg[1:]
            self._take(msg)

    def _recv(self) -> tuple:
        try:
            return pickle.loads(self._conn.recv_bytes())
        except (EOFError, OSError):
            reaped = self._reap(timeout_s=10.0)
            how = "" if reaped is None else f" ({_ending(reaped[0])})"
            raise OutputsProcessDied(f"the output process ended without a word{how}") from None

    def _take(self, msg: tuple) -> None:
        if msg[0] == "inexact":
            self.inexact = msg[1]
        elif msg[0] == "error":
            self._reap(timeout_s=10.0)
            exc = msg[1]
            raise exc

    def _reap(self, timeout_s: float):
        """Wait for the second process (killed after ``timeout_s``): (wait status, rusage),
        None where it was reaped already. ``pid`` stays until it is reaped (an interrupt
        meanwhile leaves it for ``abort``)."""
        if self.pid is None:
            return None
        deadline = time.monotonic() + timeout_s
        while True:
            got, status, ru = os.wait4(self.pid, os.WNOHANG)
            if not got and time.monotonic() > deadline:
                os.kill(self.pid, signal.SIGKILL)
                got, status, ru = os.wait4(self.pid, 0)
            if got:
                self.pid = None
                return status, ru
            time.sleep(0.002)


def _buffer(conn: Connection, which: str) -> None:
    """The socket under ``conn`` with a ``PIPE_BUFFER_BYTES`` buffer (``which``: SO_SNDBUF or SO_RCVBUF)."""
    import socket
    with socket.socket(fileno=os.dup(conn.fileno())) as sock:
        sock.setsockopt(socket.SOL_SOCKET, getattr(socket, which), PIPE_BUFFER_BYTES)


def _ending(status: int) -> str:
    return f"signal {os.WTERMSIG(status)}" if os.WIFSIGNALED(status) else \
        f"exit code {os.waitstatus_to_exitcode(status)}"


def _serve(conn: Connection, factory) -> int:
    """The second process: ``factory(*args)`` (``start``) driven by the messages; 0 when finished."""
    outs = None
    try:
        signal.signal(signal.SIGTERM, _stop)
        msg = pickle.loads(conn.recv_bytes())
        if msg[0] != "start":                             # (the first process gave up before it started)
            return 1
        outs = factory(*msg[1])
        said = 0
        while True:
            try:
                msg = pickle.loads(conn.recv_bytes())
            except (EOFError, OSError):                   # the first process has gone
                outs.abort()
                return 1
            kind = msg[0]
            if kind == "add":
                outs.add(msg[1])
            elif kind == "truth":
                outs.add_truth(*msg[1:])
            elif kind == "drain":
                conn.send(("drained", None))
            elif kind == "finish":
                facts, truth_part = outs.finish(None, msg[1])
                conn.send(("finished", facts, truth_part, outs.defects, outs.quality))
                return 0
            if len(outs.inexact) != said:
                said = len(outs.inexact)
                conn.send(("inexact", list(outs.inexact)))
    except (KeyboardInterrupt, _Stopped):                 # Ctrl-C reaches both processes: the first reports it;
        if outs is not None:                              # or the first gave up (abort)
            outs.abort()
        return 130
    except BaseException as exc:  # noqa: BLE001 - every error goes back to the first process
        if outs is not None:
            outs.abort()
        try:
            conn.send(("error", _portable(exc)))
        except OSError:
            pass
        return 1


class _Stopped(BaseException):
    """SIGTERM in the second process (``OutputsProcess.abort``)."""


def _stop(signum, frame):
    raise _Stopped


def _portable(exc: BaseException) -> BaseException:
    """The exception itself where it pickles, else a RuntimeError with its message."""
    try:
        pickle.loads(pickle.dumps(exc))
        return exc
    except Exception:  # noqa: BLE001 - any exception that does not survive the pipe
        return RuntimeError(f"{type(exc).__name__}: {exc}")
