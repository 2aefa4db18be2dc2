"""A fork server for the tests' ``dyrac`` processes: the command's imports paid once, not per process.

Inside a guest kernel every import goes through its host file system, and one
``dyrac sim-ecu`` spends seconds importing numpy, scipy and python-can before it
opens a bus. The vcan tier starts two or three such processes per test. Here one
server process imports the command once; each ``dyrac ...`` process of a test is
then a ``fork`` of it that runs :func:`dyrac.cli.main.main` with its own
arguments, working folder, environment, stdin, stdout and stderr.

A forked child is a process like any other: its own pid, its own pipes, signals
sent to it act on it, and its exit status (a signal's too) is the one a new
process would have. What it skips is the interpreter's start-up; the tests where
start-up is the point (tests/test_startup.py, the host tier's signal and exit
status tests) start real processes.

:class:`Popen` is :class:`subprocess.Popen` with the child forked by the server
when the command is ``python -m dyrac...`` and a server runs (``DYRAC_FORKSERVER``
names its socket); any other command starts as usual.

The server: ``python -m tests.forkserver SOCKET``. It prints ``ready`` once it
listens. Protocol, one connection per child: the client sends a JSON request
(argv, cwd, env) with three file descriptors (SCM_RIGHTS: stdin, stdout, stderr);
the server answers the child's pid (8 bytes), then, when the child has ended, its
exit status (8 bytes, signed: ``-N`` for signal N, as :attr:`Popen.returncode`).
"""

from __future__ import annotations

import faulthandler
import json
import os
import selectors
import signal
import socket
import struct
import subprocess
import sys
import threading
from typing import Any

ENV = "DYRAC_FORKSERVER"
#: the subcommands whose modules the server imports (those the vcan tier runs); others import
#: in the child, as they would in a new process
PRELOADED = ("sim", "run", "sim-ecu", "check", "conformance", "monitor", "replay")
_INT = struct.Struct("<q")
#: the command forms the tests use: ``python -m dyrac.cli.main``, ``python -m dyrac``
_PREFIXES = ((sys.executable, "-m", "dyrac.cli.main"), (sys.executable, "-m", "dyrac"))


def _recv_exact(conn: socket.socket, n: int) -> bytes:
    data = b""
    while len(data) < n:
        chunk = conn.recv(n - len(data))
        if not chunk:
            raise EOFError("fork server closed the connection")
        data += chunk
    return data


# -- the server ----------------------------------------------------------------------------
def _child(conn: socket.socket, listener: socket.socket, request: dict[str, Any], fds: list[int]) -> None:
    """In the forked child: become the requested ``dyrac`` process; never returns."""
    code = 1
    try:
        listener.close()
        conn.close()
        for target, fd in enumerate(fds):
            os.dup2(fd, target)
        for fd in fds:
            if fd > 2:
                os.close(fd)
        # the signal dispositions a new Python process starts with
        signal.signal(signal.SIGINT, signal.default_int_handler)
        signal.signal(signal.SIGTERM, signal.SIG_DFL)
        signal.signal(signal.SIGCHLD, signal.SIG_DFL)
        signal.signal(signal.SIGPIPE, signal.SIG_IGN)
        # SIGABRT (and a crash) writes every thread's stack to the child's stderr: the tests send it
        # to a process that outlived its wait (:func:`end`), so a hang shows where it is
        faulthandler.enable()
        os.chdir(request["cwd"])
        os.environ.clear()
        os.environ.update(request["env"])
        sys.argv = ["dyrac", *request["argv"]]
        from dyrac.cli.main import main

        try:
            code = main(request["argv"])
        except SystemExit as exc:
            if exc.code is None:
                code = 0
            elif isinstance(exc.code, int):
                code = exc.code
            else:
                print(exc.code, file=sys.stderr)
                code = 1
        except KeyboardInterrupt:  # as the interpreter ends on one: by the signal itself
            sys.stderr.flush()
            signal.signal(signal.SIGINT, signal.SIG_DFL)
            os.kill(os.getpid(), signal.SIGINT)
        except BaseException:
            import traceback

            traceback.print_exc()
            code = 1
        import atexit

        atexit._run_exitfuncs()
    finally:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:
                pass
        os._exit(code if isinstance(code, int) and 0 <= code <= 255 else 1)


def serve(path: str) -> None:
    """Import the command, listen on ``path`` and fork a child per request, until SIGTERM."""
    # one BLAS thread: no threads but this one may exist when the server forks
    for name in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(name, "1")
    import dyrac.cli.main as cli
    import dyrac.sim_ecu.actuator  # noqa: F401  (the simulated nodes' physics)
    import dyrac.sim_ecu.handle  # noqa: F401
    from can.interfaces.socketcan import SocketcanBus  # noqa: F401

    for name in PRELOADED:
        cli.command_module(name)
    if threading.active_count() != 1:
        raise SystemExit(f"fork server: {threading.active_count()} threads after the imports")

    listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
    listener.bind(path)
    listener.listen(64)
    sel = selectors.DefaultSelector()
    sel.register(listener, selectors.EVENT_READ, None)
    children: dict[int, socket.socket] = {}  # pid -> its client's connection
    stop = []
    signal.signal(signal.SIGTERM, lambda *_: stop.append(1))
    signal.signal(signal.SIGINT, lambda *_: stop.append(1))
    print("ready", flush=True)
    while not stop:
        for key, _ in sel.select(timeout=0.05 if children else 0.5):
            if key.data is None:
                conn, _ = listener.accept()
                msg, fds, _, _ = socket.recv_fds(conn, 1 << 20, 3)
                request = json.loads(msg)
                pid = os.fork()
                if pid == 0:
                    sel.close()
                    _child(conn, listener, request, fds)
                for fd in fds:
                    os.close(fd)
                conn.sendall(_INT.pack(pid))
                children[pid] = conn
        while children:
            try:
                pid, status = os.waitpid(-1, os.WNOHANG)
            except ChildProcessError:
                break
            if pid == 0:
                break
            conn = children.pop(pid, None)
            if conn is not None:
                try:
                    conn.sendall(_INT.pack(os.waitstatus_to_exitcode(status)))
                except OSError:
                    pass
                conn.close()
    for pid in children:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    listener.close()


# -- the client ------------------------------------------------------------------------------
def dyrac_args(args: Any) -> list[str] | None:
    """The ``dyrac`` arguments of a command line, or None when it is not a ``dyrac`` command."""
    if isinstance(args, (str, bytes)):
        return None
    args = list(args)
    for prefix in _PREFIXES:
        if tuple(args[:len(prefix)]) == prefix:
            return [str(a) for a in args[len(prefix):]]
    return None


class Popen(subprocess.Popen):
    """:class:`subprocess.Popen`, the ``dyrac`` commands forked by the fork server when one runs."""

    def __init__(self, args: Any, *a: Any, **kw: Any) -> None:
        self._fs_args = dyrac_args(args)
        self._fs_path = os.environ.get(ENV)
        self._fs_conn: socket.socket | None = None
        if self._fs_args is not None and self._fs_path:
            for unsupported in ("preexec_fn", "start_new_session", "process_group", "pass_fds", "shell"):
                if kw.get(unsupported):
                    raise ValueError(f"fork server: {unsupported} is not supported; use subprocess")
        super().__init__(args, *a, **kw)

    @property
    def forked(self) -> bool:
        return self._fs_conn is not None

    def _execute_child(self, args: Any, executable: Any, preexec_fn: Any, close_fds: Any, pass_fds: Any,
                       cwd: Any, env: Any, startupinfo: Any, creationflags: Any, shell: Any,
                       p2cread: int, p2cwrite: int, c2pread: int, c2pwrite: int, errread: int,
                       errwrite: int, *rest: Any) -> None:
        if self._fs_args is None or not self._fs_path:
            return super()._execute_child(args, executable, preexec_fn, close_fds, pass_fds, cwd, env,
                                          startupinfo, creationflags, shell, p2cread, p2cwrite, c2pread,
                                          c2pwrite, errread, errwrite, *rest)
        fds = [p2cread if p2cread != -1 else 0, c2pwrite if c2pwrite != -1 else 1,
               errwrite if errwrite != -1 else 2]
        request = {"argv": self._fs_args, "cwd": os.fspath(cwd) if cwd is not None else os.getcwd(),
                   "env": {os.fsdecode(k): os.fsdecode(v) for k, v in (env if env is not None
                                                                      else os.environ).items()}}
        conn = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        try:
            conn.connect(self._fs_path)
            socket.send_fds(conn, [json.dumps(request).encode()], fds)
            self.pid = _INT.unpack(_recv_exact(conn, _INT.size))[0]
        except BaseException:
            conn.close()
            raise
        finally:
            # the child's ends of the pipes: the server passed them on (as Popen does after a fork)
            self._close_pipe_fds(p2cread, p2cwrite, c2pread, c2pwrite, errread, errwrite)
        self._fs_conn = conn
        self._child_created = True

    def __del__(self, *a: Any, **kw: Any) -> None:
        # a forked child whose Popen is dropped while it runs (a test that failed before its clean-up)
        # is killed, not left on the bus for the next test; subprocess would keep polling it
        # (``subprocess._active``) through a connection that is gone by then
        if self._fs_conn is not None and self.returncode is None and self.pid:
            try:
                os.kill(self.pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
            self._fs_collect(10.0)
            return
        if self._fs_conn is not None:
            return
        super().__del__(*a, **kw)

    def _fs_collect(self, timeout: float | None) -> bool:
        conn = self._fs_conn
        assert conn is not None
        if conn.fileno() == -1:  # collected already, or closed with the object
            if self.returncode is None:
                self.returncode = -signal.SIGKILL
            return True
        conn.settimeout(timeout)
        try:
            data = _recv_exact(conn, _INT.size)
        except (TimeoutError, BlockingIOError, socket.timeout):
            return False
        except EOFError:  # the server is gone: the child was killed with it
            self.returncode = -signal.SIGKILL
        else:
            self.returncode = _INT.unpack(data)[0]
        conn.close()
        return True

    def _internal_poll(self, _deadstate: Any = None, **kw: Any) -> int | None:
        if self._fs_conn is None:
            return super()._internal_poll(_deadstate, **kw)
        if self.returncode is None:
            with self._waitpid_lock:
                if self.returncode is None:
                    self._fs_collect(0.0)
        return self.returncode

    def _wait(self, timeout: float | None) -> int:
        if self._fs_conn is None:
            return super()._wait(timeout)
        if self.returncode is not None:
            return self.returncode
        with self._waitpid_lock:
            if self.returncode is None and not self._fs_collect(timeout):
                raise subprocess.TimeoutExpired(self.args, timeout)
        return self.returncode  # type: ignore[return-value]


def end(proc: subprocess.Popen, sig: int = signal.SIGTERM, timeout: float = 120) -> tuple[Any, Any]:
    """Send ``sig`` to ``proc`` (when it still runs) and collect its output, whatever happens.

    A process still there after ``timeout`` s is a hang, not slowness: it gets SIGABRT (a forked
    child writes every thread's stack to its stderr), then SIGKILL, and the test fails with that
    stderr, so the process never stays to disturb the next test.
    """
    if proc.poll() is None:
        proc.send_signal(sig)
    try:
        return proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        pass
    try:
        proc.send_signal(signal.SIGABRT)
        stdout, stderr = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        stdout, stderr = proc.communicate()
    raise AssertionError(f"{proc.args} did not end within {timeout:g} s of signal {int(sig)}; "
                         f"its stderr:\n{stderr}")


def run(*popenargs: Any, input: Any = None, capture_output: bool = False, timeout: float | None = None,
        check: bool = False, **kwargs: Any) -> subprocess.CompletedProcess:
    """:func:`subprocess.run` on :class:`Popen`."""
    if capture_output:
        kwargs["stdout"] = subprocess.PIPE
        kwargs["stderr"] = subprocess.PIPE
    if input is not None:
        kwargs["stdin"] = subprocess.PIPE
    with Popen(*popenargs, **kwargs) as process:
        try:
            stdout, stderr = process.communicate(input, timeout=timeout)
        except subprocess.TimeoutExpired as exc:
            process.kill()
            exc.stdout, exc.stderr = process.communicate()
            raise
        except BaseException:
            process.kill()
            raise
        retcode = process.poll()
        if check and retcode:
            raise subprocess.CalledProcessError(retcode, process.args, output=stdout, stderr=stderr)
    return subprocess.CompletedProcess(process.args, retcode, stdout, stderr)  # type: ignore[arg-type]


def main() -> None:
    if len(sys.argv) != 2:
        raise SystemExit("usage: python -m tests.forkserver SOCKET")
    serve(sys.argv[1])


if __name__ == "__main__":
    main()
