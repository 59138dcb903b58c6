"""A dask.distributed cluster for ``hallnb reproduce --seeds`` and ``hallnb design``.

``--scheduler ADDRESS`` connects to a running scheduler (``tcp://host:8786``);
``--scheduler local`` starts a :class:`distributed.LocalCluster` of worker processes on
this machine and stops it afterwards. dask and distributed are an optional extra
(``pip install -e ".[cluster]"``); without them :func:`connect` says so.

What a worker needs and what comes back is in docs/reproduce.md (*On a cluster*):
every worker runs the same ``hallnb`` and the same Python packages; the notebooks are
sent to it, it runs a seed's chain in a temporary folder of its own and sends back the
files (executed notebooks, figures, tables, data, results), which the driver writes
under ``OUT``.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from typing import Any

from hallnb.errors import InputError

#: The ``--scheduler`` value that starts a cluster on this machine.
LOCAL = "local"

#: Seconds to wait for a scheduler before giving up.
CONNECT_TIMEOUT_S = 30.0


def require_distributed(what: str = "--scheduler") -> Any:
    """The ``distributed`` module, or an :class:`InputError` saying how to install it.

    Parameters
    ----------
    what : str
        The option that needs it, named in the message.
    """
    try:
        import distributed
    except ImportError as exc:
        raise InputError(
            f"{what}: expected dask.distributed to be installed, it is not ({exc}); "
            'install the cluster extra: pip install -e ".[cluster]" '
            '(or pip install "dask[distributed]")'
        ) from exc
    return distributed


def is_client(obj: object) -> bool:
    """Whether ``obj`` is a :class:`distributed.Client` (without importing distributed)."""
    return type(obj).__module__.split(".")[0] == "distributed" and hasattr(obj, "get_executor")


@contextlib.contextmanager
def connect(
    scheduler: str,
    *,
    workers: int | None = None,
    timeout: float = CONNECT_TIMEOUT_S,
    what: str = "--scheduler",
) -> Iterator[Any]:
    """A :class:`distributed.Client` of the scheduler at ``scheduler``, closed afterwards.

    Parameters
    ----------
    scheduler : str
        A scheduler's address (``tcp://10.0.0.5:8786``, ``10.0.0.5:8786``) or
        :data:`LOCAL`: a :class:`distributed.LocalCluster` on this machine, its workers
        processes of one thread each (a notebook's kernel client must not share a
        process with another), stopped when the block ends.
    workers : int, optional
        Worker processes of the local cluster (default: the CPU count). Only with
        :data:`LOCAL`; a running cluster has the workers it has.
    timeout : float
        Seconds to wait for the scheduler at an address.
    what : str
        The option named in error messages.

    Yields
    ------
    distributed.Client
    """
    distributed = require_distributed(what)
    scheduler = str(scheduler).strip()
    if not scheduler:
        raise InputError(f"{what}: expected a scheduler address (tcp://host:8786) or 'local'")
    if scheduler == LOCAL:
        n = workers if workers is not None else (os.cpu_count() or 1)
        if n < 1:
            raise InputError(f"{what} local: expected at least 1 worker, got {n}")
        with (
            distributed.LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                dashboard_address=None,
            ) as cluster,
            distributed.Client(cluster) as client,
        ):
            yield client
        return
    if workers is not None:
        raise InputError(
            f"{what} {scheduler}: the number of workers is the cluster's; "
            "--jobs/--workers only size a --scheduler local cluster"
        )
    try:
        client = distributed.Client(scheduler, timeout=timeout)
    except (OSError, ValueError, TypeError) as exc:
        raise InputError(
            f"{what} {scheduler}: expected a running dask scheduler at that address "
            f"(tcp://host:port), got {type(exc).__name__}: {exc}"
        ) from exc
    with client:
        yield client
