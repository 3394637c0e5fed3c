"""Run parts of the reconstruction in forked child processes.

:class:`Children` starts one child per call with ``os.fork``; :func:`forked` runs one
call here and the others in children at the same time; :func:`map_shared` shares the
items of a map out among this process and its children through a shared counter. A
child sees the parent's memory as it was at the fork (copy on write: no inputs are
pickled) and hands its result back through a file in ``/dev/shm``: a protocol-5 pickle
whose array buffers are written raw, out of band, and mapped back here (``mmap``), so
large arrays cost one write and no unpickling copy; a call that returns an iterator
has each item written and mapped back on its own. A call that raises hands its
exception back as its result; the caller raises it where the serial order would.

Every child is waited for (no zombies), and killed first when this process leaves
early (an error, an interruption). The numba kernels a child calls are the parent's
when it called them before the fork, else they load from the on-disk cache.
"""

from __future__ import annotations

import glob
import mmap
import os
import pickle
import signal
import struct
import sys
import tempfile
import traceback
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

__all__ = ["Children", "attempt", "auto_workers", "balanced_chunks", "forked", "map_shared"]

#: Buffers in the result file start at multiples of this (array alignment).
ALIGN = 64
_HEAD = struct.Struct("<QQ")   # pickle length, number of buffers
_LEN = struct.Struct("<Q")


#: ``/dev/shm`` takes the results only with this much free space (a container's may be
#: tiny); else the default temporary folder does.
SHM_FREE = 1 << 30


def scratch_dir() -> str | None:
    """``/dev/shm`` when it is writable and has :data:`SHM_FREE` free, else ``None``
    (the default temporary folder)."""
    shm = "/dev/shm"
    try:
        st = os.statvfs(shm)
    except OSError:
        return None
    return shm if os.access(shm, os.W_OK) and st.f_bavail * st.f_frsize >= SHM_FREE else None


def cores() -> int:
    """CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # pragma: no cover - not Linux
        return os.cpu_count() or 1


def auto_workers(workers: int, size: int, sizes: tuple[int, int]) -> int:
    """Processes to use: ``workers`` when given (>= 1); for 0 (auto), two when ``size``
    lies in ``[sizes[0], sizes[1])``, this machine has two cores and ``os.fork``, and the
    last minute's load average leaves a core idle (below the cores less one half), else
    one. With the second core busy, a forked worker only shares the first one: measured
    5-20 % slower than one process on the 2-core machine with one other job."""
    if workers < 0:
        raise ValueError(f"workers must be >= 0; got {workers}")
    if not hasattr(os, "fork"):  # pragma: no cover - not POSIX
        return 1
    if workers:
        return workers
    n = min(2, cores())
    idle = os.getloadavg()[0] < cores() - 0.5
    return n if idle and sizes[0] <= size < sizes[1] else 1


def balanced_chunks(costs: Sequence[float], parts: int) -> list[range]:
    """Split ``range(len(costs))`` into at most ``parts`` contiguous, non-empty ranges of
    about equal total cost."""
    n = len(costs)
    parts = max(1, min(parts, n))
    cum = np.cumsum(np.asarray(costs, dtype=np.float64))
    total = cum[-1] if n else 0.0
    cuts = [0]
    for i in range(1, parts):
        c = int(np.searchsorted(cum, total * i / parts)) + 1
        cuts.append(min(max(c, cuts[-1] + 1), n - (parts - i)))
    cuts.append(n)
    return [range(a, b) for a, b in zip(cuts[:-1], cuts[1:])]


class Children:
    """Forked children, one per call, started at once; :meth:`result` waits for one.

    A call that returns an iterator (a generator) has each item written to its own file
    as it comes (the child holds one at a time) and mapped back one by one, so an item's
    pages are freed here when its arrays are. Use as a context manager: on leaving it,
    children not yet waited for are killed and waited for, and their files removed.
    """

    def __init__(self, calls: Sequence[Callable[[], Any]]) -> None:
        self._kids: list[list] = []   # [pid (-1 once reaped), path]
        try:
            for call in calls:
                fd, path = tempfile.mkstemp(prefix=f"slicefem-{os.getpid()}-", suffix=".part",
                                            dir=scratch_dir())
                os.close(fd)
                self._kids.append([-1, path])
                pid = os.fork()
                if pid == 0:  # pragma: no cover - runs in the child
                    _child(call, path)
                self._kids[-1][0] = pid
        except BaseException:
            self.close()
            raise

    def __enter__(self) -> Children:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __len__(self) -> int:
        return len(self._kids)

    def result(self, i: int) -> Any:
        """What call ``i`` returned (a list for an iterator) or raised.

        Raises
        ------
        RuntimeError
            The child died without handing back a result (e.g. killed for memory).
        """
        kid = self._kids[i]
        if kid[0] < 0:
            raise RuntimeError(f"the result of worker {i} was taken already")
        _, status = os.waitpid(kid[0], 0)
        kid[0] = -2  # reaped
        code = os.waitstatus_to_exitcode(status)
        if code != 0:
            why = f"signal {-code}" if code < 0 else f"exit code {code}"
            raise RuntimeError(f"a reconstruction worker process died ({why}) without a result")
        streamed, res = _load(kid[1])
        if streamed:
            res = [_load(f"{kid[1]}.{j}")[1] for j in range(res)]
        return res

    def close(self) -> None:
        for kid in self._kids:
            if kid[0] > 0:
                try:
                    os.kill(kid[0], signal.SIGKILL)
                except ProcessLookupError:  # pragma: no cover - exited meanwhile
                    pass
                os.waitpid(kid[0], 0)
                kid[0] = -2
            for path in [kid[1], *glob.glob(glob.escape(kid[1]) + ".*")]:
                _unlink(path)


def forked(calls: Sequence[Callable[[], Any]]) -> list[Any]:
    """``[f() for f in calls]``, the first here and each other one in its own forked
    child (:class:`Children`), all at the same time. A call that raised has its
    exception as its result.

    Raises
    ------
    RuntimeError
        A child died without handing back a result (e.g. killed for memory).
    """
    if not calls:
        return []
    with Children(calls[1:]) as kids:
        first = attempt(calls[0])
        return [first, *(kids.result(i) for i in range(len(kids)))]


def map_shared(fn: Callable[[Any], Any], items: Sequence[Any], costs: Sequence[float],
               workers: int) -> list[Any]:
    """``[fn(x) for x in items]`` in ``workers`` processes (this one and forked
    children) that take the items one at a time, the costliest first, from a shared
    counter; the first exception in item order is raised."""
    if workers <= 1 or len(items) < 2:
        return [fn(x) for x in items]
    import multiprocessing

    order = sorted(range(len(items)), key=lambda i: -costs[i])
    taken = multiprocessing.get_context("fork").Value("q", 0)

    def take() -> dict[int, Any]:
        done = {}
        while True:
            with taken.get_lock():
                j = taken.value
                taken.value = j + 1
            if j >= len(order):
                return done
            done[order[j]] = attempt(fn, items[order[j]])

    out: dict[int, Any] = {}
    for res in forked([take] * min(workers, len(items))):
        if isinstance(res, BaseException):
            raise res
        out.update(res)
    results = [out[i] for i in range(len(items))]
    for res in results:
        if isinstance(res, BaseException):
            raise res
    return results


def attempt(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)``, or the exception it raised (for the caller to raise where the
    serial order would)."""
    try:
        return fn(*args)
    except Exception as err:  # noqa: BLE001 - handed to the caller as the result
        return err


def _unlink(path: str) -> None:
    try:
        os.unlink(path)
    except FileNotFoundError:
        pass


def _child(call: Callable[[], Any], path: str) -> None:  # pragma: no cover - in the child
    """Run ``call`` and write its result (or exception) to ``path``; never returns."""
    code = 1
    try:
        res = attempt(call)
        streamed = isinstance(res, Iterator)
        if streamed:
            n = 0
            try:
                for item in res:
                    _dump(f"{path}.{n}", (False, item))
                    n += 1
                res = n
            except Exception as err:  # noqa: BLE001 - the iterator raised: its result
                res, streamed = err, False
        try:
            _dump(path, (streamed, res))
        except Exception:  # noqa: BLE001 - e.g. an exception that does not pickle
            if not isinstance(res, BaseException):
                raise
            _dump(path, (False, RuntimeError(f"{type(res).__name__}: {res}\n" + "".join(
                traceback.format_exception(res)))))
        code = 0
    except BaseException:  # noqa: BLE001 - say why on stderr, exit non-zero
        traceback.print_exc()
        sys.stderr.flush()
    finally:
        os._exit(code)


def _dump(path: str, obj: Any) -> None:
    bufs: list[pickle.PickleBuffer] = []
    head = pickle.dumps(obj, protocol=5, buffer_callback=bufs.append)
    views = [b.raw() for b in bufs]
    with open(path, "wb") as fh:
        fh.write(_HEAD.pack(len(head), len(views)))
        for v in views:
            fh.write(_LEN.pack(v.nbytes))
        fh.write(head)
        for v in views:
            fh.write(b"\0" * (-fh.tell() % ALIGN))
            fh.write(v)


def _load(path: str) -> Any:
    """What :func:`_dump` wrote to ``path`` (which is removed; the arrays keep its pages
    mapped while they live)."""
    try:
        with open(path, "rb") as fh:
            mm = mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_COPY)
    finally:
        _unlink(path)
    n_head, n_bufs = _HEAD.unpack_from(mm, 0)
    off = _HEAD.size
    sizes = [_LEN.unpack_from(mm, off + i * _LEN.size)[0] for i in range(n_bufs)]
    off += n_bufs * _LEN.size
    view = memoryview(mm)
    head = view[off:off + n_head]
    off += n_head
    buffers = []
    for size in sizes:
        off += -off % ALIGN
        buffers.append(view[off:off + size])
        off += size
    return pickle.loads(head, buffers=buffers)
