"""Running samples on Dask: a LocalCluster or a running scheduler, one task per sample, results
handed to the caller as each arrives (the results store appends them), and the progress a person
watches: samples done, rate, pass rate so far and an ETA (a tqdm bar on a terminal, a plain line
every tenth of the campaign in a pipe or a log)."""
from __future__ import annotations

import asyncio
import concurrent.futures
import os
import sys
import time

from codegen.robot import ConfigError

from firmware_sim.campaign.draws import Plan
from firmware_sim.campaign.sample import CampaignError, NominalController, fly_sample

CONNECT_TIMEOUT_S = 10.0          # reaching a --scheduler
WORKER_WAIT_S = 60.0              # for the first worker to join a --scheduler


class Progress:
    """Samples done (of the campaign's total, those from a resumed log included), rate, pass rate
    so far and ETA; a bar on a terminal, otherwise one line per tenth of the campaign."""

    def __init__(self, total: int, done: int = 0, passed: int = 0, enabled: bool = True):
        from tqdm import tqdm  # noqa: PLC0415
        self.total, self.done, self.passed, self.enabled = total, done, passed, enabled
        self.start_done, self.started = done, time.perf_counter()
        self.tty = enabled and sys.stderr.isatty()
        self.bar = tqdm(total=total, initial=done, desc="campaign", unit="flight", file=sys.stderr,
                        disable=not self.tty, smoothing=0.05, dynamic_ncols=True)
        self.step = max(1, total // 10)

    def pass_rate(self) -> str:
        return f"{self.passed / self.done:.3f}" if self.done else "n/a"

    def update(self, passed: bool) -> None:
        self.done += 1
        self.passed += bool(passed)
        self.bar.update(1)
        self.bar.set_postfix_str(f"pass rate {self.pass_rate()}", refresh=False)
        if self.enabled and not self.tty and (self.done % self.step == 0 or self.done == self.total):
            elapsed = time.perf_counter() - self.started
            flown = self.done - self.start_done
            rate = flown / elapsed if elapsed > 0 else 0.0
            eta = (self.total - self.done) / rate if rate > 0 else float("nan")
            print(f"campaign: {self.done}/{self.total} flights, {rate:.2f} flights/s, pass rate so far "
                  f"{self.pass_rate()}, ETA {eta:.0f} s", file=sys.stderr, flush=True)

    def close(self) -> None:
        self.bar.close()


def _lost(err: BaseException) -> bool:
    """The cluster went away (scheduler gone, connection closed), as opposed to a sample failing."""
    from distributed.comm.core import CommClosedError  # noqa: PLC0415
    return isinstance(err, (CommClosedError, OSError, TimeoutError, asyncio.CancelledError,
                            concurrent.futures.CancelledError))


def run_samples(client, controller: NominalController, plan: Plan, indices, on_result=None,
                progress: Progress | None = None) -> list[dict]:
    """Fly ``indices`` on the cluster behind ``client``; the results in completion order.

    The controller and plan are scattered to every worker once; one task per sample.  A worker
    lost mid-flight has its samples rerun elsewhere by the scheduler.  ``on_result(result, done)``
    is called on the client as each sample arrives (before the next is awaited).  A scheduler
    that goes away raises CampaignError naming how many samples finished."""
    import uuid  # noqa: PLC0415

    from distributed import as_completed  # noqa: PLC0415
    indices = [int(i) for i in indices]
    results: list[dict] = []
    futures: list = []
    scattered: list = []
    try:
        scattered = client.scatter([controller, plan], broadcast=True, hash=False)
        controller_f, plan_f = scattered
        token = uuid.uuid4().hex[:8]
        futures = client.map(fly_sample, indices, key=[f"campaign-{token}-sample-{i}" for i in indices],
                             controller=controller_f, plan=plan_f)
        index_of = {f.key: i for f, i in zip(futures, indices)}
        for fut in as_completed(futures):
            try:
                res = fut.result()
            except BaseException as err:  # the sample's own error, KilledWorker, or the cluster gone
                if _lost(err) or fut.status == "cancelled" or client.status != "running":
                    raise
                raise CampaignError(f"sample {index_of[fut.key]} failed on the cluster: "
                                    f"{type(err).__name__}: {str(err).splitlines()[0] if str(err) else ''}") from None
            results.append(res)
            fut.release()
            if progress is not None:
                progress.update(res["row"]["passed"])
            if on_result is not None:
                on_result(res, len(results))
    except CampaignError:
        raise
    except BaseException as err:
        if isinstance(err, KeyboardInterrupt) or not (_lost(err) or client.status != "running"):
            raise
        raise CampaignError(f"lost the Dask scheduler ({type(err).__name__}) after {len(results)} of "
                            f"{len(indices)} flights of this run") from None
    finally:
        for f in futures:
            if not f.done():
                f.cancel()
        for f in scattered:
            f.release()
    return results


def _local_cluster(workers: int):
    import logging  # noqa: PLC0415

    from distributed import LocalCluster  # noqa: PLC0415
    return LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None,
                        host="127.0.0.1", silence_logs=logging.CRITICAL)


def connect(scheduler: str, workers: int | None):
    """(client, cluster or None, worker count) for ``--scheduler`` and ``--workers``."""
    from distributed import Client  # noqa: PLC0415
    if scheduler == "local":
        k = workers if workers is not None else (os.cpu_count() or 1)
        cluster = _local_cluster(k)
        try:
            return Client(cluster), cluster, k
        except BaseException:
            cluster.close()
            raise
    import logging  # noqa: PLC0415
    # distributed logs a traceback when the scheduler goes away; the campaign says so in one line
    for name in ["distributed", *logging.root.manager.loggerDict]:
        if name.startswith("distributed"):
            logging.getLogger(name).setLevel(logging.CRITICAL)
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as err:
        raise ConfigError(f"--scheduler {scheduler}: cannot connect ({str(err).splitlines()[0][:120]})") from None
    try:
        client.wait_for_workers(1, timeout=WORKER_WAIT_S)
    except (TimeoutError, OSError):
        client.close()
        raise ConfigError(f"--scheduler {scheduler}: no worker joined within {WORKER_WAIT_S:g} s") from None
    info = client.scheduler_info()["workers"]
    for addr, w in info.items():
        if w.get("nthreads", 1) > 1:
            print(f"mpcgen: note: worker {addr} has {w['nthreads']} threads; its samples run one at a time "
                  "(one static solver workspace per process): start workers with --nthreads 1", file=sys.stderr)
    return client, None, len(info)
