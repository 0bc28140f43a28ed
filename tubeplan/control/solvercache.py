"""The compiled fatrop solvers on disk: one folder per problem, its lock, and the child process that compiles it.

A compiled solver is keyed by a hash of the serialised problem functions, fatrop's options, the
compiler flags, how it is built and stored (:data:`_LAYOUT`) and the CasADi version; nothing of
tubeplan's own code or paths enters the key.
"""
from __future__ import annotations

import hashlib
import json
import logging
import os
import re
import shutil
import stat
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Optional

import casadi as ca

from tubeplan.core.cachedir import cache_root
from tubeplan.core.casadi_calls import deferred_sigint

__all__ = ["compiled_solver", "PendingCompile", "have_compiler", "solver_cache_dir", "COMPILE_POLL"]

log = logging.getLogger(__name__)

#: The CasADi version, part of every compiled solver's key and folder.
_CASADI_VERSION: str = ca.__version__  # type: ignore[attr-defined]  # missing from casadi's type information


def compiled_solver(nlp: dict, opts: dict, flags: tuple, cache_dir: Path, background: bool = False) -> tuple:
    """fatrop with the problem functions of ``nlp`` compiled to C, from the disk cache when present.

    The compiled library ``libfhocp.so`` and the serialised solver ``solver.casadi`` (which
    links to the library by its absolute path) live in one folder per problem,
    ``<store>/fhocp-fatrop-<hash>/`` (see :func:`_solver_store`); a lock file makes concurrent
    processes compile a problem once, and loading only reads the folder. The compile runs in a
    child process started in that folder (this process never changes its working directory);
    no path ever reaches a shell unless it is made of plain characters.

    Returns ``(solver, pending)``. ``solver`` is None when the solver is not (yet) compiled: then
    ``pending`` (a :class:`PendingCompile`, else None) watches a compile under way, this process's
    own (``background``) or another process's. ``nlp`` is the NLP of a
    :class:`~tubeplan.control.fhocp.FhocpNlp`, ``opts`` fatrop's options, ``flags`` the compiler's.
    """
    with deferred_sigint():
        fn = ca.Function("fhocp_nlp", [nlp["x"], nlp["p"]], [nlp["f"], nlp["g"]], ["x", "p"], ["f", "g"])
        serialized = fn.serialize()
    text = serialized + repr(sorted(opts.items())) + repr(flags) + _LAYOUT + _CASADI_VERSION
    key = hashlib.sha256(text.encode()).hexdigest()[:24]
    store = _solver_store(cache_dir)
    if store is None:
        return None, None
    folder = store / f"fhocp-fatrop-{key}"
    saved = folder / "solver.casadi"
    loaded = _load_solver(saved)
    if loaded is not None:
        return loaded, None
    jit = dict(opts, jit=True, compiler="shell", jit_serialize="link", jit_cleanup=False,
               jit_temp_suffix=False, jit_name="fhocp_jit",
               jit_options={"flags": list(flags), "cleanup": False, "verbose": False,
                            "temp_suffix": False, "name": "libfhocp"})
    lock_path = store / f"fhocp-fatrop-{key}.lock"
    lock = None
    try:
        store.mkdir(parents=True, exist_ok=True)
        _remove_stale(store)
        lock = open(lock_path, "a")
        if not _lock(lock, block=False) and _FLOCK:  # another process compiles it: solve meanwhile
            lock.close()
            return None, PendingCompile(saved, lock_path)
        loaded = _load_solver(saved)  # compiled by another process meanwhile
        if loaded is not None:
            lock.close()
            return loaded, None
        shutil.rmtree(folder, ignore_errors=True)
        folder.mkdir()
        child = _CompileChild(serialized, jit, folder, saved)
        pending = PendingCompile(saved, lock_path, lock, child)
        lock = None  # the pending compile holds it now
    except (RuntimeError, OSError) as exc:
        if lock is not None:
            lock.close()
        log.warning("warning: compiling the FHOCP failed (%s); using the uncompiled solver", exc)
        return None, None
    if background:
        return None, pending
    result = pending.result(wait=True)
    return (None if result is False else result), None


class PendingCompile:
    """A compiled solver on its way to ``saved``: this process's compile (``child``) or another's.

    :meth:`result` is None while it is not there, the loaded solver once it is, and False when it
    will not come (the compile failed, or the other process gave up). Without waiting it looks at
    most every :data:`COMPILE_POLL` seconds, so that a solve pays a clock read.
    """

    def __init__(self, saved: Path, lock_path: Path, lock=None, child: Optional["_CompileChild"] = None):
        self.saved, self.lock_path, self.lock, self.child = saved, lock_path, lock, child
        self._next = 0.0

    def result(self, wait: bool):
        if not wait:
            now = time.monotonic()
            if now < self._next:
                return None
            self._next = now + COMPILE_POLL
        if self.child is not None:
            return self._own(self.child, self.lock, wait)
        return self._other(wait)

    def _own(self, child: "_CompileChild", lock, wait: bool):
        try:
            if not child.finish(wait):
                return None
        except BaseException:  # Ctrl-C while waiting: no half-built solver stays behind
            child.kill()
            shutil.rmtree(self.saved.parent, ignore_errors=True)
            lock.close()
            raise
        try:
            child.check()
        except (RuntimeError, OSError) as exc:
            shutil.rmtree(self.saved.parent, ignore_errors=True)
            log.warning("warning: compiling the FHOCP failed (%s); using the uncompiled solver", exc)
            return False
        finally:
            lock.close()
        loaded = _load_solver(self.saved)
        return False if loaded is None else loaded

    def _other(self, wait: bool):
        if self.saved.exists():
            loaded = _load_solver(self.saved)
            return False if loaded is None else loaded
        try:
            with open(self.lock_path, "a") as lock:
                if not _lock(lock, block=wait):
                    return None  # still compiling
        except OSError:
            return False
        loaded = _load_solver(self.saved)  # the lock is free: the compile is over, done or not
        return False if loaded is None else loaded


class _CompileChild:
    """The compile of a fatrop solver in a child process whose working directory is ``folder``.

    CasADi writes its generated files to the working directory; the child gets it as the ``cwd`` of
    :class:`subprocess.Popen`, the problem as a serialised CasADi function and the options as JSON
    on its standard input. It runs while this process goes on, and puts the solver in place itself
    (so that processes waiting for it see it at once); :meth:`finish` says (or waits until) it has
    ended, :meth:`check` raises ``RuntimeError`` when it failed.
    """

    def __init__(self, serialized: str, options: dict, folder: Path, saved: Path):
        from tubeplan.core.tempfiles import temporary_path

        self.folder, self.saved = folder, saved
        self.output = temporary_path(saved)
        request = {"parent": os.getpid(), "name": "fhocp_fatrop", "nlp": serialized, "options": options,
                   "output": self.output.name, "final": saved.name}
        # the child imports the CasADi this process uses, wherever it was found
        here = os.path.dirname(os.path.dirname(os.path.abspath(ca.__file__)))
        env = dict(os.environ, PYTHONPATH=os.pathsep.join(p for p in (here, os.environ.get("PYTHONPATH")) if p))
        self.stderr = tempfile.TemporaryFile()
        with tempfile.TemporaryFile() as stdin:  # a file, not a pipe: the request is written at once
            stdin.write(json.dumps(request).encode())
            stdin.seek(0)
            self.proc = subprocess.Popen([sys.executable, "-c", _COMPILE], stdin=stdin, stdout=subprocess.DEVNULL,
                                         stderr=self.stderr, cwd=folder, env=env)

    def finish(self, wait: bool) -> bool:
        """Whether the child has ended (with ``wait``, after waiting for it)."""
        if wait:
            self.proc.wait()
        return self.proc.poll() is not None

    def kill(self) -> None:
        """End the child now."""
        self.proc.kill()
        self.proc.wait()
        self.stderr.close()

    def check(self) -> None:
        """Raise ``RuntimeError`` with the child's last words unless the solver is in place."""
        try:
            if self.proc.returncode != 0 or not self.saved.exists():
                self.stderr.seek(0)
                lines = self.stderr.read().decode(errors="replace").strip().splitlines()
                raise RuntimeError((lines or [f"exit status {self.proc.returncode}"])[-1])
        finally:
            self.stderr.close()


#: Seconds between two looks of a solving backend at a compile under way.
COMPILE_POLL = 0.05


def solver_cache_dir() -> Path:
    """Where compiled solvers are kept by default: the user's cache, one folder per CasADi version."""
    return cache_root() / f"casadi-{_CASADI_VERSION}"


try:
    import fcntl as _fcntl  # noqa: F401
    _FLOCK = True
except ImportError:  # not POSIX
    _FLOCK = False


def _lock(handle, block: bool = True) -> bool:
    """Take an exclusive lock on an open file; without ``block``, False when another holds it."""
    try:
        import fcntl
    except ImportError:  # not POSIX: no lock, at worst two processes compile the same problem
        return block  # and nothing is removed as abandoned
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | (0 if block else fcntl.LOCK_NB))
    except BlockingIOError:
        return False
    return True


def _load_solver(path: Path):
    """A compiled solver saved by :func:`compiled_solver`, or None.

    Loading reads the solver and the library it links to; it writes nothing (the solver was built
    with fixed file names, so CasADi reserves no temporary source file for it).
    """
    if not path.exists():
        return None
    try:
        with deferred_sigint():
            return ca.Function.load(str(path))
    except (RuntimeError, OSError):
        log.info("ignoring unreadable compiled solver %s", path)
        return None


def have_compiler() -> bool:
    """Whether a C compiler (gcc or cc) is on PATH, to compile the fatrop solver with."""
    return shutil.which("gcc") is not None or shutil.which("cc") is not None


#: Characters of a path a POSIX shell reads as one plain word. CasADi's compiler plugin runs the C
#: compiler through the shell with the absolute paths of its files unquoted, so compiled solvers
#: only ever live in folders whose absolute path consists of these.
_SHELL_SAFE = re.compile(r"[A-Za-z0-9_./+,=@%:-]+")

#: How the compiled solver is built and stored; part of its cache key.
_LAYOUT = "link fhocp_jit libfhocp v2"

#: The compile runs in a child process, in the solver's folder (CasADi writes its files to the
#: working directory; changing the directory of this process would affect every thread). It gets
#: the problem as a serialised CasADi function and the solver options as JSON on stdin.
_COMPILE = r"""
import ctypes, json, os, signal, sys
request = json.load(sys.stdin)
try:  # die with the parent (Linux)
    ctypes.CDLL(None).prctl(1, int(signal.SIGKILL))  # PR_SET_PDEATHSIG
except (AttributeError, OSError):
    pass
if os.getppid() != request["parent"]:
    sys.exit(3)
import casadi as ca
solver = ca.nlpsol(request["name"], "fatrop", ca.Function.deserialize(request["nlp"]), request["options"])
solver.save(request["output"])
for junk in ("fhocp_jit.c", "libfhocp.o"):
    if os.path.exists(junk):
        os.unlink(junk)
os.replace(request["output"], request["final"])  # in place at once: other processes are waiting for it
"""


def _private_folder(path: Path) -> bool:
    """Create ``path`` (mode 0700) or check that it is a real folder only this user can write."""
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        st = path.lstat()
    except OSError:
        return False
    return (stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o022)


def _solver_store(cache_dir: Path) -> Optional[Path]:
    """The folder for compiled solvers: the cache folder, or a shell-safe private one.

    When the cache folder's absolute path holds characters a shell would interpret (a space, ``;``,
    quotes...), the compiled libraries go to ``<temp>/tubeplan-<uid>/<hash of the cache path>/``
    instead, checked to be owned and writable by this user only (a library is code that gets run).
    None when no such folder exists (the solver is then not compiled).
    """
    if _SHELL_SAFE.fullmatch(str(cache_dir)):
        return cache_dir
    uid = os.getuid() if hasattr(os, "getuid") else None
    tag = hashlib.sha256(str(cache_dir).encode()).hexdigest()[:16]
    root = Path(os.path.abspath(tempfile.gettempdir())) / f"tubeplan-{uid}"
    store = root / tag / cache_dir.name
    if uid is None or not _SHELL_SAFE.fullmatch(str(store)) or not _private_folder(root):
        log.warning("warning: the solver cache %s has characters a shell would interpret and no safe "
                    "folder was found for compiled solvers; the solver is not compiled", cache_dir)
        return None
    log.info("compiled solvers go to %s (the path of the cache %s has characters a shell would interpret)",
             store, cache_dir)
    return store


def _remove_stale(store: Path) -> None:
    """Remove what runs killed while compiling left in ``store``.

    Temporaries of dead processes (see :mod:`tubeplan.core.tempfiles`), a problem folder without its
    solver whose lock nobody holds (a compile that never finished), and the empty ``jit_tmp*.c``
    files that earlier versions left behind when loading.
    """
    from tubeplan.core.tempfiles import UNNAMED_AGE, remove_stale

    remove_stale(store)
    now = time.time()
    for folder in store.glob("fhocp-fatrop-*"):
        if not folder.is_dir():
            continue
        remove_stale(folder)
        for junk in folder.glob("jit_tmp*.c"):
            try:
                if junk.stat().st_size == 0 and now - junk.stat().st_mtime > UNNAMED_AGE:
                    junk.unlink()
            except OSError:
                pass
        if (folder / "solver.casadi").exists():
            continue
        try:
            with open(store / f"{folder.name}.lock", "a") as lock:
                if _lock(lock, block=False) and not (folder / "solver.casadi").exists():
                    shutil.rmtree(folder, ignore_errors=True)
        except OSError:
            pass
