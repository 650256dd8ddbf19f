"""Independent runs on Dask distributed: an embedded `LocalCluster` (one
single-threaded process worker per core, listening on 127.0.0.1 only) by
default, or an existing cluster by its scheduler's address (`dask scheduler`,
`dask worker`). `study`, `diagnose` and `fault-matrix` take the same options
for it (`add_cluster_arguments`).

A call that fails, whatever the failure (Drake's aborts reach Python as
SystemExit), fails once: the worker catches it and returns a `CallFailed`
(`run_calls`), so the worker lives on and Dask does not run the call again
elsewhere. A worker that dies (out of memory, a signal) is replaced, and
Dask runs its calls again on another, as many times as its
``distributed.scheduler.allowed-failures`` allows.

The client waits ``distributed.comm.timeouts.connect`` (30 s unless the
Dask configuration says otherwise, e.g. the environment variable
``DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT=5s``) for a scheduler."""

import contextlib
import dataclasses
import ipaddress
import os
import signal
import sys
import urllib.parse

from systems.model.validation import check


def add_cluster_arguments(parser, one_in_process: bool = False):
    """--workers | --scheduler, and the client's TLS files; with
    `one_in_process`, --workers 1 means no cluster (`run_calls`)."""
    where = parser.add_mutually_exclusive_group()
    one = "; 1 runs them in this process" if one_in_process else ""
    where.add_argument(
        "--workers",
        type=int,
        help="process workers of the embedded LocalCluster on 127.0.0.1 "
        f"(default: one per core{one})",
    )
    where.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="an existing Dask scheduler (tcp://HOST:PORT or tls://HOST:PORT)",
    )
    parser.add_argument("--tls-ca-file", help="CA certificate for a tls:// scheduler")
    parser.add_argument("--tls-cert", help="client certificate for a tls:// scheduler")
    parser.add_argument("--tls-key", help="client private key for a tls:// scheduler")


def cluster_options(args) -> dict:
    """workers, scheduler and security from `add_cluster_arguments`'s
    options, checked (ValueError naming the option)."""
    if args.workers is not None and args.workers < 1:
        raise ValueError(f"--workers must be >= 1; got {args.workers}")
    if args.scheduler is not None and not args.scheduler.startswith(
        ("tcp://", "tls://")
    ):
        raise ValueError(
            f"--scheduler must be tcp://HOST:PORT or "
            f"tls://HOST:PORT; got {args.scheduler!r}"
        )
    security = _security(args)
    if args.scheduler is not None:
        tls = args.scheduler.startswith("tls://")
        if tls and security is None:
            security = _security_from_dask_config(args.scheduler)
        if not tls and security is not None:
            raise ValueError(
                f"--scheduler {args.scheduler}: --tls-ca-file, --tls-cert and "
                "--tls-key are for a tls:// scheduler"
            )
    elif security is not None:
        raise ValueError(
            "--tls-ca-file, --tls-cert and --tls-key need a tls:// --scheduler"
        )
    return {
        "workers": args.workers,
        "scheduler": args.scheduler,
        "security": security,
    }


def _security(args):
    files = (args.tls_ca_file, args.tls_cert, args.tls_key)
    if not any(files):
        return None
    if not all(files):
        raise ValueError("--tls-ca-file, --tls-cert and --tls-key go together")
    for name, path in zip(("--tls-ca-file", "--tls-cert", "--tls-key"), files):
        if not os.path.isfile(path):
            raise ValueError(f"{name}: no such file {path!r}")
    from distributed.security import Security

    return Security(
        tls_ca_file=args.tls_ca_file,
        tls_client_cert=args.tls_cert,
        tls_client_key=args.tls_key,
        require_encryption=True,
    )


def _security_from_dask_config(scheduler: str):
    """The Security of Dask's configuration (``distributed.comm.tls.*``)
    for a tls:// `scheduler` given without the TLS options; ValueError when
    it lacks the CA or the client's certificate or key."""
    from distributed.security import Security

    security = Security()
    if not (
        security.tls_ca_file and security.tls_client_cert and security.tls_client_key
    ):
        raise ValueError(
            f"--scheduler {scheduler}: a tls:// scheduler needs --tls-ca-file, "
            "--tls-cert and --tls-key (or distributed.comm.tls.ca-file, "
            ".client.cert and .client.key in Dask's configuration)"
        )
    return security


def _check_scheduler(address: str, security=None):
    """Raises OSError or TimeoutError unless a Dask scheduler answers at
    `address` within distributed.comm.timeouts.connect: the connection, its
    handshake and an identity request each bounded (the Client's own
    handshake waits for ever on a port that accepts and never speaks)."""
    import asyncio

    import dask
    from dask.utils import parse_timedelta
    from distributed.comm import connect

    timeout = parse_timedelta(dask.config.get("distributed.comm.timeouts.connect"))
    args = {} if security is None else security.get_connection_args("client")

    async def identity():
        comm = await connect(address, timeout=timeout, **args)
        try:
            await comm.write({"op": "identity", "reply": True})
            reply = await comm.read()
        finally:
            comm.abort()
        if not (isinstance(reply, dict) and reply.get("type") == "Scheduler"):
            raise OSError(f"{address} answers, but is no Dask scheduler")

    async def bounded():
        try:
            await asyncio.wait_for(identity(), timeout)
        except TimeoutError:
            raise TimeoutError(
                f"no Dask scheduler answered within {timeout:g} s "
                "(distributed.comm.timeouts.connect)"
            ) from None

    asyncio.run(bounded())


def _is_loopback(address: str) -> bool:
    host = urllib.parse.urlparse(address).hostname or ""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


@contextlib.contextmanager
def _sigint_ignored():
    """SIGINT ignored while the block starts processes: they inherit the
    disposition (and Python installs no KeyboardInterrupt handler where
    SIGINT is ignored at start-up), so a Ctrl-C in the terminal, which
    signals the whole process group, reaches only the command, which then
    cancels the runs instead of losing its workers."""
    try:
        previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread: no handler to set
        yield
        return
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


@contextlib.contextmanager
def dask_client(
    workers: int | None = None, scheduler: str | None = None, security=None, echo=print
):
    """A distributed Client: to `scheduler` (with `security`, a
    distributed.Security, for tls:// addresses) or to an embedded
    LocalCluster of `workers` process workers bound to 127.0.0.1."""
    from distributed import Client, LocalCluster

    if scheduler is not None:
        if scheduler.startswith("tcp://") and not _is_loopback(scheduler):
            echo(
                f"warning: {scheduler} is an unencrypted scheduler off this "
                "machine: anyone who reaches its port can run code on the "
                "cluster. Prefer tls:// with certificates (see README).",
                file=sys.stderr,
            )
        try:
            _check_scheduler(scheduler, security)
            # No timeout given: distributed.comm.timeouts.connect.
            client = Client(scheduler, security=security)
        except (OSError, TimeoutError) as e:
            raise ValueError(
                f"--scheduler {scheduler}: cannot connect: "
                f"{failure_message(e) if not str(e) else ' '.join(str(e).split())}"
            ) from e
        with client:
            yield client
        return
    n = workers or os.cpu_count() or 1
    check("--workers", n, "an integer >= 1", lambda v: int(v) == v and v >= 1)
    # Python systems hold the GIL: one single-threaded process per core.
    with _sigint_ignored():
        cluster = LocalCluster(
            n_workers=int(n),
            threads_per_worker=1,
            processes=True,
            host="127.0.0.1",
            dashboard_address="127.0.0.1:0",
            silence_logs=40,
        )
    with cluster, Client(cluster) as client:
        yield client


def failure_message(error: BaseException) -> str:
    """One line: the exception's type and message."""
    return " ".join(f"{type(error).__name__}: {error}".split())


@dataclasses.dataclass
class CallFailed:
    """What a call that raised returns through `run_calls`: its error as one
    line, and the traceback."""

    error: str
    traceback: str = ""


def guarded(function, *args):
    """`function(*args)`, or a `CallFailed` for any exception it raises
    (SystemExit included), but KeyboardInterrupt, which is the caller's."""
    try:
        return function(*args)
    except KeyboardInterrupt:
        raise
    except BaseException as e:
        import traceback

        return CallFailed(failure_message(e), traceback.format_exc(limit=8))


def run_calls(
    calls,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    security=None,
    progress=None,
    on_result=None,
    stop=None,
    echo=print,
) -> list:
    """The results of `calls` ((function, args) pairs of module-level
    functions and picklable arguments), in their order: one task each on
    Dask (`dask_client`), or in this process, one after the other, when
    `workers` is 1 and there is no `scheduler`. As each call finishes,
    `progress` (a tqdm bar) is advanced and `on_result(k, result)` called.
    When `stop()` turns true (read between calls in this process, twice a
    second on Dask) the calls not finished are cancelled, and their results
    are None. A call that raises (SystemExit included; KeyboardInterrupt
    is raised here) gives a `CallFailed` in its place, once: the worker
    lives on and the call is not run again. A call whose worker died
    beyond Dask's retries gives a `CallFailed` too."""
    results = [None] * len(calls)

    def finished(k, result):
        results[k] = result
        if progress is not None:
            progress.update(1)
        if on_result is not None:
            on_result(k, result)

    if scheduler is None and workers == 1:
        for k, (function, args) in enumerate(calls):
            if stop is not None and stop():
                break
            finished(k, guarded(function, *args))
        return results
    with dask_client(workers, scheduler, security, echo) as client:
        futures = {
            client.submit(guarded, function, *args, pure=False): k
            for k, (function, args) in enumerate(calls)
        }
        for future in finished_futures(client, futures, stop):
            try:
                result = future.result()
            except Exception as e:  # lost with its workers (KilledWorker)
                result = CallFailed(failure_message(e))
            finished(futures[future], result)
    return results


def finished_futures(client, futures, stop=None):
    """Yields `futures` as they finish. When `stop()` (read twice a second)
    turns true, cancels those not finished and ends: fewer are yielded."""
    from distributed import wait

    pending = set(futures)
    while pending:
        if stop is not None and stop():
            client.cancel(list(pending))
            return
        try:
            finished, pending = wait(
                pending, timeout=0.5, return_when="FIRST_COMPLETED"
            )
        except TimeoutError:
            continue
        yield from finished
