"""Where independent jobs run: this machine's processes (the default) or a Ray cluster.

`run_parallel` maps a picklable `run_one` over a list of jobs, in order, on workers that each
call `initializer(*initargs)` once (it builds the worker's environment and networks). Jobs
carry their own seeds (the one-shot evaluation seeds episode i with default_rng([seed, i])), so
the results do not depend on the backend or the worker count; `tests/test_parallel.py`
compares the backends.

Backends (`Backend.kind`):

- "local": in this process for one worker, else a pool of spawned processes;
- "ray": `workers` Ray actors (one CPU each; VecEnv's rollout workers too) on the cluster at `Backend.address` (None: a
  local Ray instance started for the call; "auto": the cluster this machine is part of). Ray
  is an optional dependency, `pip install -e ".[ray]"`; docs/RAY.md.

numpy-free and Drake-free: plain Python.
"""

import contextlib
import multiprocessing as mp
import os
from dataclasses import dataclass

BACKENDS = ("local", "ray")


class BackendError(RuntimeError):
    """A backend that cannot run: Ray not installed, a cluster address that does not answer."""


@dataclass(frozen=True)
class Backend:
    kind: str = "local"
    """'local' (processes of this machine) or 'ray'."""
    address: str | None = None
    """Ray only: the cluster's address (host:port, ray://host:port or 'auto'); None starts a
    local Ray instance for the call."""

    def __post_init__(self):
        if self.kind not in BACKENDS:
            raise BackendError(f"unknown backend {self.kind!r}; use {' or '.join(BACKENDS)}")
        if self.address is not None and self.kind != "ray":
            raise BackendError("a cluster address needs the ray backend (--backend ray)")


LOCAL = Backend()
_CURRENT = [LOCAL]


def current_backend():
    """The backend `run_parallel` and VecEnv use when not given one (`use_backend`)."""
    return _CURRENT[-1]


@contextlib.contextmanager
def use_backend(backend):
    """Within the block, run_parallel and VecEnv default to `backend` (the CLI's --backend): the
    training stages, sweeps and evaluations inside need no backend argument of their own. A ray
    backend is connected once for the whole block (a local instance takes 10-25 s to start), so
    the VecEnvs and episode pools inside reuse it instead of each starting and stopping one."""
    _CURRENT.append(backend)
    started = backend.kind == "ray" and connect_ray(import_ray(), backend.address)
    try:
        yield backend
    finally:
        _CURRENT.pop()
        if started:
            import_ray().shutdown()


def ray_cpus(ray):
    """CPUs of the connected Ray cluster (at least 1): the default worker count there."""
    return int(ray.cluster_resources().get("CPU", 1))


def run_parallel(
    run_one, jobs, *, initializer, initargs, workers=0, progress=None, chunksize=1, backend=None
):
    """[run_one(job) for job in jobs], in order. workers: 0 = one per core of this machine (Ray:
    of the cluster), never more than the jobs; progress(done, total) after each job; backend:
    None = current_backend()."""
    backend = backend or current_backend()
    if backend.kind == "ray":
        return _run_ray(run_one, jobs, initializer, initargs, workers, progress, backend.address)
    workers = min(workers or os.cpu_count() or 1, len(jobs))
    if workers <= 1:
        initializer(*initargs)
        return _collect(map(run_one, jobs), len(jobs), progress)
    with mp.get_context("spawn").Pool(workers, initializer=initializer, initargs=initargs) as pool:
        return _collect(pool.imap(run_one, jobs, chunksize=chunksize), len(jobs), progress)


def _collect(results, total, progress):
    out = []
    for rec in results:
        out.append(rec)
        if progress:
            progress(len(out), total)
    return out


def import_ray():
    try:
        import ray
    except ImportError:
        raise BackendError('--backend ray needs Ray: pip install -e ".[ray]"') from None
    return ray


def check_address(address, timeout_s=3.0):
    """BackendError when a host:port cluster address does not accept a connection within
    timeout_s [s] (Ray itself would retry for a minute). 'auto', ray:// addresses and None are
    left to Ray."""
    import socket

    if address is None or address == "auto" or "://" in address:
        return
    host, _, port = address.rpartition(":")
    if not host or not port.isdigit():
        raise BackendError(f"Ray address {address!r}: expected host:port, ray://host:port or auto")
    try:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()
    except OSError as err:
        raise BackendError(
            f"cannot reach the Ray cluster at {address} ({err}); start it with `ray start --head` "
            "or check the address (ray status on the head node)"
        ) from None


def connect_ray(ray, address):
    """ray.init for this call -> whether this call started it (and must shut it down)."""
    if ray.is_initialized():
        return False
    kwargs = dict(include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        if address is None:
            ray.init(**kwargs)
        else:
            ray.init(address=address, **kwargs)
    except (ConnectionError, RuntimeError, ValueError) as err:
        where = "a local Ray instance" if address is None else f"the Ray cluster at {address!r}"
        raise BackendError(
            f"cannot start or reach {where} ({err}); check the address (ray status on the head node)"
        ) from None
    return True


class _Actor:
    """One worker: the initializer's state lives in this actor's process (module globals)."""

    def __init__(self, initializer, initargs):
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        initializer(*initargs)

    def run(self, run_one, job):
        return run_one(job)


def _run_ray(run_one, jobs, initializer, initargs, workers, progress, address):
    ray = import_ray()
    from ray.util import ActorPool

    started = connect_ray(ray, address)
    try:
        workers = max(1, min(workers or ray_cpus(ray), len(jobs)))
        actor = ray.remote(num_cpus=1)(_Actor)
        pool = ActorPool([actor.remote(initializer, initargs) for _ in range(workers)])
        return _collect(pool.map(lambda a, job: a.run.remote(run_one, job), jobs), len(jobs), progress)
    finally:
        if started:
            ray.shutdown()
