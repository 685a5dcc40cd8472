"""The one execution layer: a function over many items, in order, here, in processes or on Dask.

Campaigns (:mod:`phasepose.campaign`), the experiments
(:mod:`phasepose.experiments`) and the measurement pool
(:mod:`phasepose.parallel`) all run through one protocol.  A runner is built
with a *work* function and a *state*, and ``runner.map(pairs)`` calls
``work(state, item, array)`` for each ``(item, array)`` pair, yielding an
:class:`Outcome` per pair in the order given, whatever order the workers
finish in:

* :class:`InlineRunner` calls it in this process;
* :class:`ProcessRunner` in worker processes of this machine (started with
  ``spawn``): each receives the work and the state once; arrays travel
  through shared memory (two slots per worker: while it works on one, the
  next is copied into the other), the items through a pipe;
* :class:`DaskRunner` on an existing Dask distributed cluster.

An error raised by the work is the outcome's ``error``; a worker process that
dies gives the item it was working on a :class:`WorkerDied` error (and, with
``restart``, is replaced; the items queued behind it are sent again).  A
worker that cannot start (the classic case: a script without an
``if __name__ == "__main__":`` guard, which every spawned worker imports
again) raises :class:`WorkerStartupError` before any item is run.

The workers' lifetime is tied to their parent: each watches it and exits as
soon as it is gone, even when it was killed (SIGKILL), so that neither the
workers nor the resource tracker they share outlive it.  Each worker limits
its BLAS and OpenMP pools to one thread (``threadpoolctl``): the processes are
the parallelism.  What a worker writes on its standard error is kept in a
temporary file and shown only when it fails.
"""

from __future__ import annotations

import collections
import contextlib
import multiprocessing
import os
import signal
import sys
import tempfile
import threading
from dataclasses import dataclass
from multiprocessing import connection, shared_memory
from typing import Any, Callable, Iterable, Iterator

import numpy as np

__all__ = ["Frames", "Outcome", "WorkerDied", "WorkerStartupError", "refuse_in_bootstrap",
           "InlineRunner", "ProcessRunner", "DaskRunner", "default_jobs", "jobs_warning",
           "progress_bar"]

#: Items in flight per worker process: the one worked on and the next.
SLOTS = 2


def default_jobs() -> int:
    """The cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not on Linux
        return max(1, os.cpu_count() or 1)


def check_jobs(jobs, name: str = "jobs") -> int:
    """``jobs`` as a positive int (None: :func:`default_jobs`), or a one-line ValueError."""
    if jobs is None:
        return default_jobs()
    if isinstance(jobs, bool) or not isinstance(jobs, (int, np.integer)) or jobs < 1:
        raise ValueError(f"{name} must be a positive integer, got {jobs!r}")
    return int(jobs)


def jobs_warning(jobs: int | None) -> str | None:
    """A one-line warning when more processes than cores are asked for (they are not capped:
    they share the cores, for no gain in speed and more memory), else None."""
    cores = default_jobs()
    if jobs is not None and jobs > cores:
        return (f"{jobs} worker processes asked for, but this process may use {cores} "
                f"core{'s' if cores > 1 else ''}: they will share them (no faster, more "
                "memory)")
    return None


def progress_bar(total: int | None, *, desc: str, unit: str, initial: int = 0,
                 enabled: bool = True, stream=None):
    """The one progress bar of the package (tqdm), on standard error by default.

    Drawn only when ``enabled`` and the stream is a terminal; messages meant
    to go through it are printed with ``tqdm.write``.
    """
    from tqdm import tqdm

    stream = sys.stderr if stream is None else stream
    tty = bool(getattr(stream, "isatty", lambda: False)())
    return tqdm(total=total, initial=initial, desc=desc, unit=unit, file=stream,
                disable=not (enabled and tty), dynamic_ncols=True, leave=False,
                mininterval=0.1)


@dataclass
class Outcome:
    """What became of one item: the work's ``value``, or the ``error`` it raised
    (a :class:`WorkerDied` when its worker process ended abruptly).  ``array``
    is the array given with the item."""

    item: Any
    value: Any = None
    error: BaseException | None = None
    array: Any = None


class WorkerDied(Exception):
    """The worker working on an item ended abruptly (a crash, the out-of-memory killer)."""

    def __init__(self, worker: int | None, exitcode: int | None, last_words: str = "",
                 where: str = "process"):
        self.worker, self.exitcode, self.last_words, self.where = (worker, exitcode,
                                                                   last_words, where)
        detail = f" (exit status {exitcode})" if exitcode is not None else ""
        said = f"; it said: {last_words}" if last_words else ""
        super().__init__(f"the {where} ended abruptly{detail}{said}")


class WorkerStartupError(RuntimeError):
    """The worker processes could not start: nothing was run."""


def refuse_in_bootstrap(what: str) -> None:
    """Refuse to start ``what`` in a worker process that is importing the main script
    again (a script without ``if __name__ == "__main__":``, run with spawned workers):
    the parent then reports a start-up failure, and nothing is touched twice."""
    if getattr(multiprocessing.current_process(), "_inheriting", False):
        raise RuntimeError(f"a worker process, importing the main script again, reached "
                           f"{what}: the script lacks 'if __name__ == \"__main__\":'")


# -- this process --------------------------------------------------------------------
class _Unpooled:
    """What a runner without processes of its own to end has: nothing to close."""

    def close(self) -> None:
        pass

    terminate = close

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class InlineRunner(_Unpooled):
    """Run every item in this process, one after the other."""

    jobs = 1

    def __init__(self, work: Callable, state=None):
        self.work, self.state = work, state

    def map(self, pairs: Iterable[tuple]) -> Iterator[Outcome]:
        for item, array in pairs:
            try:
                yield Outcome(item, self.work(self.state, item, array), array=array)
            except Exception as exc:  # noqa: BLE001 - the outcome says what happened
                yield Outcome(item, error=exc, array=array)



# -- worker processes -------------------------------------------------------------------
_LIMITS = None  # the worker's thread limits, kept alive


def _watch_parent() -> None:
    """Exit this worker as soon as its parent is gone (killed or not)."""
    parent = multiprocessing.parent_process()
    ppid = os.getppid()
    sentinel = getattr(parent, "sentinel", None)

    def watch():
        while True:
            if sentinel is not None:
                try:
                    if connection.wait([sentinel], timeout=1.0):
                        os._exit(3)
                except OSError:
                    os._exit(3)
            else:
                threading.Event().wait(1.0)
            if os.getppid() != ppid:
                os._exit(3)

    threading.Thread(target=watch, name="phasepose-parent-watch", daemon=True).start()


def _limit_threads() -> None:
    global _LIMITS
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # then the BLAS pools keep their own size
        return
    _LIMITS = threadpool_limits(limits=1)


def _attach(name: str) -> shared_memory.SharedMemory:
    """Open a slot the parent created, without taking over its cleanup.

    The parent unlinks its slots.  Before Python 3.13 attaching registers the
    segment with the resource tracker all the processes share as well, which
    then complains when the parent unlinks it: so registration is skipped.
    """
    try:
        return shared_memory.SharedMemory(name=name, track=False)
    except TypeError:  # Python < 3.13: no track argument
        from multiprocessing import resource_tracker

        register = resource_tracker.register
        resource_tracker.register = lambda *args, **kwargs: None
        try:
            return shared_memory.SharedMemory(name=name)
        finally:
            resource_tracker.register = register


def _worker_main(conn) -> None:
    """A worker process: receive the work and its state, then run items until told to stop."""
    # Ctrl-C reaches the whole process group: the parent decides what to do.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _watch_parent()
    try:
        work, state = conn.recv()
    except Exception as exc:  # noqa: BLE001 - told to the parent, which raises it
        conn.send(("failed", f"{type(exc).__name__}: {exc}"))
        return
    _limit_threads()  # after the state's modules (numpy, scipy) are loaded
    conn.send(("ready", None))
    slots: dict[str, shared_memory.SharedMemory] = {}
    try:
        while True:
            try:
                message = conn.recv()
            except (EOFError, OSError):
                return
            if message is None:
                return
            seq, item, ref = message
            array = None
            try:
                if ref is not None and ref[0] == "slot":
                    _, name, shape, dtype = ref
                    if name not in slots:
                        slots[name] = _attach(name)
                    array = np.ndarray(shape, dtype=dtype, buffer=slots[name].buf)
                elif ref is not None:
                    array = ref[1]
                reply = (seq, True, work(state, item, array))
            except Exception as exc:  # noqa: BLE001 - sent back as the outcome's error
                reply = (seq, False, exc)
            finally:
                del array  # no view may outlive its slot
            try:
                conn.send(reply)
            except Exception as exc:  # noqa: BLE001 - an unpicklable value or error
                conn.send((seq, False, RuntimeError(f"cannot send the result back: {exc}")))
    finally:
        for shm in slots.values():
            shm.close()


@contextlib.contextmanager
def _stderr_into(fd: int):
    """Give the processes started meanwhile ``fd`` as their standard error."""
    try:
        saved = os.dup(2)
    except OSError:  # no standard error at all
        yield
        return
    try:
        try:
            sys.stderr.flush()
        except (OSError, ValueError, AttributeError):
            pass
        os.dup2(fd, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)


class Frames(list):
    """Arrays of one shape and dtype given as one item's array: a worker process receives
    them stacked, as one array, written into its slot one by one (not stacked first)."""

    @property
    def shape(self) -> tuple:
        return (len(self), *self[0].shape)

    @property
    def dtype(self):
        return self[0].dtype

    @property
    def size(self) -> int:
        return len(self) * self[0].size


def _slot_dtype(array, narrow: bool) -> np.dtype | None:
    """The dtype a slot holds ``array`` in, or None to send it through the pipe."""
    if isinstance(array, Frames):
        if not array or any(not isinstance(a, np.ndarray) or a.shape != array[0].shape
                            or a.dtype != array[0].dtype for a in array):
            return None
    elif not isinstance(array, np.ndarray):
        return None
    if array.size == 0 or array.dtype.kind not in "uifb":
        return None
    if narrow and array.dtype.kind == "f" and array.dtype.itemsize > 4:
        return np.dtype(np.float32)
    return array.dtype


class _Worker:
    def __init__(self, index, proc, conn, log):
        self.index, self.proc, self.conn, self.log = index, proc, conn, log
        self.inflight: collections.deque = collections.deque()  # (seq, slot)
        self.slots: list = [None] * SLOTS
        self.alive = True

    def free_slot(self) -> int:
        used = {slot for _, slot in self.inflight}
        return next(k for k in range(SLOTS) if k not in used)

    def last_words(self) -> str:
        """The last line the worker wrote on its standard error."""
        try:
            size = os.fstat(self.log.fileno()).st_size
            tail = os.pread(self.log.fileno(), 4096, max(0, size - 4096))
        except (OSError, ValueError, AttributeError):  # no pread on Windows
            return ""
        text = tail.decode("utf-8", "replace")
        if "bootstrapping phase" in text:  # multiprocessing's own words, over many lines
            return ("RuntimeError: the worker, importing the main script again, started "
                    "processes of its own: the script lacks 'if __name__ == \"__main__\":'")
        lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
        return lines[-1][:300] if lines else ""


class ProcessRunner:
    """Run items in worker processes of this machine.

    Parameters
    ----------
    work : callable
        ``work(state, item, array)``, at module level (workers import it).
    state
        Given to every call; sent to each worker once (a detector, say).
    jobs : int, optional
        Worker processes (default :func:`default_jobs`).
    restart : bool
        Replace a worker that dies (default); else the runner is broken
        from then on and says so.
    narrow_floats : bool
        Hold float64 arrays as float32 in the shared memory (for work that
        computes in float32 anyway: half the bytes to copy).
    window : int, optional
        Items taken from the input ahead of the one to give back next
        (default four per worker; items and arrays in flight are held here
        until given back: fewer for large ones).

    Raises
    ------
    WorkerStartupError
        When a worker cannot start; its own last message is quoted.
    """

    def __init__(self, work: Callable, state=None, jobs: int | None = None, *,
                 restart: bool = True, narrow_floats: bool = False,
                 window: int | None = None):
        refuse_in_bootstrap("a campaign's worker processes")
        self.work, self.state = work, state
        self.jobs = check_jobs(jobs)
        self.window = 4 * self.jobs if window is None else max(SLOTS * self.jobs, int(window))
        self.restart, self.narrow = restart, narrow_floats
        self._context = multiprocessing.get_context("spawn")
        self._workers: list[_Worker] = []
        self._broken: str | None = None
        self._closed = False
        self._seq = 0
        try:
            for i in range(self.jobs):
                self._workers.append(self._spawn(i))
            for w in self._workers:
                self._hand_over(w)
            for w in self._workers:
                self._wait_ready(w)
        except BaseException:
            self.terminate()
            raise

    # -- lifetime ---------------------------------------------------------------------
    def _spawn(self, index: int) -> _Worker:
        parent, child = self._context.Pipe()
        proc = self._context.Process(target=_worker_main, args=(child,), daemon=True,
                                     name=f"phasepose-worker-{index}")
        log = tempfile.TemporaryFile()
        with _stderr_into(log.fileno()):
            proc.start()
        child.close()
        return _Worker(index, proc, parent, log)

    def _hand_over(self, w: _Worker) -> None:
        try:
            w.conn.send((self.work, self.state))
        except OSError:
            pass  # it died already: _wait_ready says how

    def _wait_ready(self, w: _Worker) -> None:
        try:
            kind, detail = w.conn.recv()
        except (EOFError, OSError):
            w.proc.join(timeout=5)
            kind, detail = "died", w.last_words()
        if kind == "ready":
            return
        code = w.proc.exitcode
        status = f"exit status {code}" if kind == "died" and code is not None else kind
        said = f": {detail}" if detail else ""
        main_file = getattr(sys.modules.get("__main__"), "__file__", None)
        if main_file and not os.path.exists(main_file):  # python - <<EOF, a notebook's kernel
            hint = (f"each worker imports the main script again, and {main_file} is not a "
                    "file: save the script in a file, its code under 'if __name__ == "
                    "\"__main__\":' (see docs/CAMPAIGNS.md), or use jobs=1")
        elif "__main__" in detail or not detail:
            hint = ("a script that starts them must do so under 'if __name__ == "
                    "\"__main__\":' (each worker imports the script again; see "
                    "docs/CAMPAIGNS.md), or use jobs=1")
        else:
            hint = "the same work with jobs=1 shows the error where it happens"
        raise WorkerStartupError(f"the worker processes could not start ({status}{said}); "
                                 f"nothing was run: {hint}")

    def _replace(self, w: _Worker) -> None:
        new = self._spawn(w.index)
        new.slots = w.slots  # the shared memory stays the parent's
        self._hand_over(new)
        try:
            self._wait_ready(new)
        except BaseException:
            self._stop(new, kill=True)
            raise
        self._workers[w.index] = new

    def _stop(self, w: _Worker, *, kill: bool) -> None:
        if not kill and w.alive:
            try:
                w.conn.send(None)
            except OSError:
                pass
            w.proc.join(timeout=10)
        if w.proc.is_alive():
            w.proc.terminate()
            w.proc.join(timeout=5)
            if w.proc.is_alive():
                w.proc.kill()
                w.proc.join()
        w.alive = False
        w.conn.close()
        w.log.close()

    def _release_slots(self) -> None:
        for w in self._workers:
            for k, shm in enumerate(w.slots):
                if shm is not None:
                    shm.close()
                    shm.unlink()
                    w.slots[k] = None

    def close(self, *, kill: bool = False) -> None:
        """Stop the workers (letting them finish, unless ``kill``) and free the shared memory."""
        if self._closed:
            return
        self._closed = True
        for w in self._workers:
            self._stop(w, kill=kill)
        self._release_slots()

    def terminate(self) -> None:
        """Stop the workers now, items in flight and all."""
        self.close(kill=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close(kill=exc[0] is not None)

    # -- items ------------------------------------------------------------------------
    def _send(self, w: _Worker, seq: int, item, array) -> bool:
        dtype = _slot_dtype(array, self.narrow)
        slot = w.free_slot()
        if dtype is None:
            ref = None if array is None else ("object", array)
        else:
            nbytes = array.size * dtype.itemsize
            shm = w.slots[slot]
            if shm is None or shm.size < nbytes:
                if shm is not None:
                    shm.close()
                    shm.unlink()
                shm = w.slots[slot] = shared_memory.SharedMemory(create=True, size=nbytes)
            view = np.ndarray(array.shape, dtype, buffer=shm.buf)
            if isinstance(array, Frames):
                for k, a in enumerate(array):
                    view[k] = a
            else:
                view[...] = array
            del view
            ref = ("slot", shm.name, array.shape, dtype.str)
        w.inflight.append((seq, slot))
        try:
            w.conn.send((seq, item, ref))
        except OSError:
            return False
        return True

    def _free_worker(self) -> _Worker | None:
        free = [w for w in self._workers if w.alive and len(w.inflight) < SLOTS]
        return min(free, key=lambda w: (len(w.inflight), w.index)) if free else None

    def map(self, pairs: Iterable[tuple]) -> Iterator[Outcome]:
        """Run ``work(state, item, array)`` for each ``(item, array)``; outcomes in order.

        Abandoned part-way, it collects what is still in flight, so that the
        next map starts clean.
        """
        if self._broken:
            raise RuntimeError(self._broken)
        if self._closed:
            raise RuntimeError("this runner is closed")
        batch = _Batch(iter(pairs), self.window)
        try:
            while True:
                self._submit(batch)
                if batch.order and batch.order[0] in batch.done:
                    seq = batch.order.popleft()
                    batch.items.pop(seq)
                    yield batch.done.pop(seq)
                elif not batch.order:
                    if not batch.exhausted:  # input left, and no worker to take it
                        raise RuntimeError(self._broken or "no worker left")
                    return
                else:
                    self._collect(batch)
        finally:
            if not self._closed:
                self._drain()

    def _submit(self, batch: "_Batch") -> None:
        while True:
            w = self._free_worker()
            if w is None:
                return
            seq = batch.next_seq(self)
            if seq is None:
                return
            if not self._send(w, seq, *batch.items[seq]):
                self._died(w, batch)

    def _collect(self, batch: "_Batch") -> None:
        busy = [w for w in self._workers if w.alive and w.inflight]
        if not busy:  # every worker is dead and not replaced
            for seq in list(batch.retry):
                batch.fail(seq, RuntimeError(self._broken or "no worker left"))
            batch.retry.clear()
            return
        for conn in connection.wait([w.conn for w in busy]):
            w = next(w for w in busy if w.conn is conn)
            try:
                seq, ok, value = w.conn.recv()
            except (EOFError, OSError):
                self._died(w, batch)
                continue
            w.inflight.popleft()
            item, array = batch.items[seq]
            batch.done[seq] = Outcome(item, value if ok else None, None if ok else value, array)

    def _died(self, w: _Worker, batch: "_Batch | None") -> None:
        """The worker ``w`` ended: blame the item it was working on, send the others again."""
        w.proc.join(timeout=5)
        died = WorkerDied(w.index, w.proc.exitcode, w.last_words())
        inflight = [seq for seq, _ in w.inflight]
        w.inflight.clear()
        self._stop(w, kill=True)
        if batch is not None and inflight:
            batch.fail(inflight[0], died)
            batch.retry.extendleft(reversed(inflight[1:]))
        if self.restart and not self._closed:
            self._replace(w)
        else:
            self._broken = f"worker {w.index} died{str(died)[len('the process ended abruptly'):]}"

    def _drain(self) -> None:
        for w in self._workers:
            while w.alive and w.inflight:
                try:
                    w.conn.recv()
                except (EOFError, OSError):
                    self._died(w, None)
                    break
                w.inflight.popleft()


class _Batch:
    """The items of one map: those pulled from the input, in order, and their outcomes."""

    def __init__(self, pairs, window: int):
        self.pairs, self.window = pairs, window
        self.order: collections.deque = collections.deque()
        self.items: dict[int, tuple] = {}
        self.done: dict[int, Outcome] = {}
        self.retry: collections.deque = collections.deque()
        self.exhausted = False

    def next_seq(self, runner) -> int | None:
        if self.retry:
            return self.retry.popleft()
        if self.exhausted or len(self.order) >= self.window:
            return None
        try:
            item, array = next(self.pairs)
        except StopIteration:
            self.exhausted = True
            return None
        seq = runner._seq
        runner._seq += 1
        self.order.append(seq)
        self.items[seq] = (item, array)
        return seq

    def fail(self, seq: int, error: BaseException) -> None:
        item, array = self.items[seq]
        self.done[seq] = Outcome(item, error=error, array=array)


# -- Dask -------------------------------------------------------------------------------
def _dask_call(work, state, item, array):
    return work(state, item, array)


_DASK_LOST = ("CancelledError", "FutureCancelledError", "CommClosedError")


class _Pending:
    __slots__ = ("item", "array", "future", "tries")

    def __init__(self, item, array, future):
        self.item, self.array, self.future, self.tries = item, array, future, 0


class DaskRunner(_Unpooled):
    """Run items on an existing Dask distributed cluster.

    Parameters
    ----------
    work, state
        As for :class:`ProcessRunner`; the state is sent with each item
        (the workers need not see this file system).  phasepose must be
        installed on the workers.
    address : str or distributed.Client
        The scheduler's address (``tcp://host:8786``), or a client.

    Notes
    -----
    An item whose worker died gets the scheduler's retries; if it still
    fails (``KilledWorker``) it is tried once more on its own, once the
    other items in flight have settled, so that an item merely in flight
    beside the culprit is run, and the culprit gets a :class:`WorkerDied`.
    """

    jobs = None

    def __init__(self, work: Callable, state, address):
        try:
            import distributed  # noqa: F401
        except ImportError:
            raise ValueError("--dask needs the optional 'dask' extra "
                             "(pip install 'phasepose[dask]')") from None
        self.work, self.state, self.address = work, state, address
        if isinstance(address, str):
            _check_address(address)


    def map(self, pairs: Iterable[tuple]) -> Iterator[Outcome]:
        client, own = self._connect()
        pending: collections.deque = collections.deque()
        try:
            yield from self._map(client, iter(pairs), pending)
        finally:
            futures = [p.future for p in pending]
            if futures:
                with contextlib.suppress(Exception):
                    client.cancel(futures)
            if own:
                with contextlib.suppress(Exception):
                    client.close()

    def _connect(self):
        from distributed import Client

        if isinstance(self.address, Client):
            return self.address, False
        try:
            return Client(self.address, set_as_default=False), True
        except (OSError, TimeoutError, ValueError) as exc:
            raise ValueError(f"cannot reach the Dask scheduler at {self.address} "
                             f"({_one_line(exc)})") from None

    def _map(self, client, pairs, pending) -> Iterator[Outcome]:
        window = 4 * (sum(client.nthreads().values()) or 1)
        while True:
            while len(pending) < window:
                pair = next(pairs, None)
                if pair is None:
                    break
                pending.append(_Pending(*pair, self._submit(client, *pair)))
            if not pending:
                return
            head = pending[0]
            outcome = self._outcome(head)
            if outcome is None:  # killed once: again, on its own
                self._settle(pending, head)
                head.future, head.tries = self._submit(client, head.item, head.array), 1
                continue
            pending.popleft()
            yield outcome

    def _submit(self, client, item, array):
        return client.submit(_dask_call, self.work, self.state, item, array, pure=False)

    def _outcome(self, p: _Pending) -> Outcome | None:
        try:
            return Outcome(p.item, p.future.result(), array=p.array)
        except Exception as exc:  # noqa: BLE001 - sorted out below
            error = exc
        name = type(error).__name__
        if name == "KilledWorker":
            if p.tries == 0:
                return None
            return Outcome(p.item, error=WorkerDied(None, None, where="Dask workers"),
                           array=p.array)
        if isinstance(error, (OSError, TimeoutError)) or name in _DASK_LOST:
            raise ValueError(f"lost the Dask cluster at {self.address} "
                             f"({name}: {_one_line(error)})") from None
        return Outcome(p.item, error=error, array=p.array)

    @staticmethod
    def _settle(pending, head) -> None:
        """Let the other items in flight finish (nothing is submitted meanwhile), so that
        if ``head`` is the culprit it takes no innocent one with it a second time."""
        for other in pending:
            if other is not head:
                with contextlib.suppress(Exception):
                    other.future.result()


def _check_address(address: str) -> None:
    """Refuse at once an address that names no scheduler (instead of a long time-out)."""
    from distributed.comm import parse_address

    try:
        scheme, loc = parse_address(address)
    except ValueError as exc:
        raise ValueError(f"--dask {address!r} is not a scheduler address ({exc}); give "
                         "one like tcp://10.0.0.1:8786") from None
    if scheme in ("tcp", "tls", "ws", "wss"):
        host, _, port = loc.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(f"--dask {address!r} is not a scheduler address: give HOST:PORT, "
                             "like tcp://10.0.0.1:8786")


def _one_line(exc) -> str:
    return " ".join(str(exc).split())
