"""The DAG's kernels (papermill engine `paperlib`): IPC sockets in a folder of their own, one retry of a
kernel that dies before its first cell, and a stop (SIGTERM/SIGINT) passed on to the kernel."""

from __future__ import annotations

import logging
import os
import shutil
import signal
import tempfile
import weakref

from jupyter_client import AsyncKernelManager
from nbclient.exceptions import CellExecutionError
from papermill.clientwrap import PapermillNotebookClient
from papermill.engines import NBClientEngine
from traitlets import default

log = logging.getLogger("papermill")
SOCKET_PATH_MAX = 100  # a Unix socket's path must stay under 108 bytes (Linux's sun_path)


class PrivateKernelManager(AsyncKernelManager):
    """A kernel whose five channels are Unix sockets in a fresh folder. TCP kernels race: the client picks
    free ports, closes them, and the kernel binds them a moment later, so two kernels started together can
    get the same port (https://github.com/nteract/papermill/issues/239 and /776). A folder of its own cannot be handed to anyone else."""

    started: weakref.WeakSet = weakref.WeakSet()  # managers with a kernel, for `pass_on_stop`

    @default("transport")
    def _ipc(self) -> str:
        return "ipc"

    @default("connection_file")
    def _private_connection_file(self) -> str:
        base = tempfile.gettempdir()
        if len(base) > SOCKET_PATH_MAX - 40:  # a long TMPDIR would leave no room for the socket names
            base = "/tmp"
        return os.path.join(tempfile.mkdtemp(prefix="paperlib-kernel-", dir=base), "kernel.json")

    async def _async_post_start_kernel(self, **kw) -> None:
        await super()._async_post_start_kernel(**kw)
        PrivateKernelManager.started.add(self)

    async def _async_cleanup_resources(self, restart: bool = False) -> None:
        folder = os.path.dirname(self.connection_file)
        await super()._async_cleanup_resources(restart=restart)
        if not restart:
            PrivateKernelManager.started.discard(self)
            shutil.rmtree(folder, ignore_errors=True)

    # nbclient cleans up a kernel that died through `cleanup_resources`, which AsyncKernelManager binds to
    # KernelManager's own method, not to the override above: without this the dead kernel's folder stays.
    cleanup_resources = _async_cleanup_resources


class _Stop:
    """The first SIGTERM/SIGINT/SIGUSR1 (the launcher's) papermill gets, passed on to its kernels as SIGINT (Jupyter's interrupt:
    a training loop checkpoints at its next episode end, other code gets KeyboardInterrupt). Kernels sit
    in sessions of their own, so a signal to make's process group never reaches them by itself."""

    name: str | None = None

    @classmethod
    def handle(cls, signum, _frame) -> None:
        cls.name = cls.name or signal.Signals(signum).name
        for km in list(PrivateKernelManager.started):
            pid = getattr(km.provisioner, "pid", None)
            if pid:
                try:
                    os.kill(pid, signal.SIGINT)
                except ProcessLookupError:
                    pass


class _Client(PapermillNotebookClient):
    """Papermill's client; after a stop no further cell starts (an idle kernel ignores interrupts)."""

    async def async_execute_cell(self, cell, cell_index, *args, **kwargs):
        if _Stop.name is not None:
            raise CellExecutionError("", "RunStopped", f"stopped by {_Stop.name} before cell {cell_index}")
        return await super().async_execute_cell(cell, cell_index, *args, **kwargs)


def _any_cell_started(nb) -> bool:
    return any(c.get("metadata", {}).get("papermill", {}).get("status", "pending") != "pending" for c in nb.cells)


class Engine(NBClientEngine):
    """papermill's nbclient engine with `PrivateKernelManager` kernels, stops passed on, and one retry
    of a kernel that died before running anything (`papermill --engine paperlib`)."""

    @classmethod
    def execute_managed_notebook(
        cls,
        nb_man,
        kernel_name,
        log_output=False,
        stdout_file=None,
        stderr_file=None,
        start_timeout=60,
        execution_timeout=None,
        **kwargs,
    ):
        kwargs = {k: v for k, v in kwargs.items() if k not in ("input_path", "timeout", "startup_timeout")}
        kwargs.setdefault("kernel_manager_class", PrivateKernelManager)
        previous = {s: signal.signal(s, _Stop.handle) for s in (signal.SIGTERM, signal.SIGINT, signal.SIGUSR1)}
        try:
            for attempt in (1, 2):
                client = _Client(
                    nb_man,
                    timeout=execution_timeout,
                    startup_timeout=start_timeout,
                    kernel_name=kernel_name,
                    log=log,
                    log_output=log_output,
                    stdout_file=stdout_file,
                    stderr_file=stderr_file,
                    **kwargs,
                )
                try:
                    return client.execute()
                except Exception as e:
                    if attempt == 2 or _Stop.name is not None or _any_cell_started(nb_man.nb):
                        raise
                    log.warning(
                        f"the kernel died before its first cell ({type(e).__name__}: {e}); starting a new kernel, once"
                    )
        finally:
            for s, h in previous.items():
                signal.signal(s, h)
