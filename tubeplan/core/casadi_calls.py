"""Calling CasADi functions: Ctrl-C held back during a call (also used for Dask's client), and buffered evaluation."""
from __future__ import annotations

import contextlib
import signal
import threading

import casadi as ca
import numpy as np

__all__ = ["deferred_sigint", "BufferedFunction"]


class deferred_sigint(contextlib.ContextDecorator):
    """Context manager (or, as ``@deferred_sigint()``, decorator): a Ctrl-C (SIGINT) arriving inside
    is held back until the block ends.

    A KeyboardInterrupt raised inside a CasADi call is mishandled there: a solver stops as if it
    had failed and the interrupt is lost; a call returns a result with the exception set
    (``SystemError``); or the argument conversion takes it for a wrong argument type
    (``NotImplementedError``) and the interrupt is lost. So every CasADi call, symbolic ones
    included, runs in such a block. Within it, in the main thread, SIGINT only records that it
    came; on leaving, the previous handler is back and gets the signal (by default:
    ``KeyboardInterrupt`` raised here, outside CasADi). Blocks nest. Elsewhere, and where SIGINT
    is ignored, the block changes nothing.
    """

    __slots__ = ("_previous", "_pending", "_inner")

    #: the blocks open in the main thread; an inner block leaves the outer one's handler in place
    #: (it would only hand a Ctrl-C on to it), so that nested calls cost no system call
    _open = 0
    _holding = None  # the handler of the outermost open block

    def _recreate_cm(self):
        return type(self)()  # a fresh block for every call of a decorated function (calls may nest)

    def __enter__(self):
        self._previous = None
        self._pending = False
        self._inner = False
        if threading.current_thread() is not threading.main_thread():
            return self
        if deferred_sigint._open and signal.getsignal(signal.SIGINT) == deferred_sigint._holding:
            self._inner = True
            deferred_sigint._open += 1
            return self
        previous = signal.getsignal(signal.SIGINT)
        if callable(previous):
            signal.signal(signal.SIGINT, self._hold)
            self._previous = previous
            deferred_sigint._open += 1
            deferred_sigint._holding = self._hold
        return self

    def _hold(self, signum, frame):
        self._pending = True

    def __exit__(self, exc_type, exc, tb):
        if self._inner:
            deferred_sigint._open -= 1
            return False
        previous = self._previous
        if previous is None:
            return False
        deferred_sigint._open -= 1
        deferred_sigint._holding = None
        signal.signal(signal.SIGINT, previous)
        if self._pending:
            previous(signal.SIGINT, None)  # default_int_handler raises KeyboardInterrupt
        return False


class BufferedFunction:
    """A CasADi function evaluated through persistent numpy buffers (no per-call conversion)."""

    @deferred_sigint()
    def __init__(self, fn: ca.Function):
        self.fn = fn
        self._buf, self._eval = fn.buffer()
        self.inputs = [np.zeros(fn.nnz_in(i)) for i in range(fn.n_in())]
        self.outputs = [np.zeros(fn.nnz_out(i)) for i in range(fn.n_out())]
        for i, a in enumerate(self.inputs):
            self._buf.set_arg(i, a.data)  # type: ignore[call-arg]  # casadi's stub wants the size, which its wrapper takes from the buffer
        for i, a in enumerate(self.outputs):
            self._buf.set_res(i, a.data)  # type: ignore[call-arg]  # casadi's stub wants the size, which its wrapper takes from the buffer
        self.index_in = {name: i for i, name in enumerate(fn.name_in())}
        self.index_out = {name: i for i, name in enumerate(fn.name_out())}

    def __call__(self, **kwargs) -> dict:
        """Evaluate with the named inputs; the outputs are views of the buffers (copy what you keep)."""
        for name, value in kwargs.items():
            self.inputs[self.index_in[name]][:] = value
        with deferred_sigint():
            self._eval()
        return {name: self.outputs[i] for name, i in self.index_out.items()}

    def stats(self) -> dict:
        """Statistics of the last evaluation through the buffer (its own memory)."""
        return self._buf.stats()
