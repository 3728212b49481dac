"""Ray for imap: joining a cluster or starting a private local one, and Ray errors as one line.

Used by the Ray collector (``collector.backend: ray``, :mod:`imap.rl.trainer`) and by
``imap-eval --ray`` (:func:`imap.eval.protocols.run_jobs`). Ray is the optional ``dist`` extra
(``bash scripts/bootstrap.sh --dist``); every node of a cluster needs the same set-up, lavapipe
included (docs/scaling.md).

A private local cluster is bound to 127.0.0.1: Ray would otherwise publish this machine's network
address and listen on every interface (it maps even ``--node-ip-address 127.0.0.1`` to that address).
``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` is Ray's own switch for a loopback-only node (its default
on macOS and Windows); it is set while the node starts, for the Ray processes it spawns.
"""

from __future__ import annotations

import contextlib
import math
import os
import re
from typing import Iterator

from torchrl.collectors import Collector
from torchrl.collectors.distributed import RayCollector

LOCAL = "local"  # ray.init's address for "start a new local cluster, do not join one"
_LOOPBACK_ONLY = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
_EXC_LINE = re.compile(r"^([A-Za-z_][\w.]*(?:Error|Exception)): (.+)$", re.M)


class RayUnavailableError(ValueError):
    """Ray is not installed, or the cluster cannot host what was asked for."""


def require_ray(what: str):
    """The ``ray`` module, or a one-line error naming the extra to install."""
    try:
        import ray
    except ImportError:
        raise RayUnavailableError(f"{what} needs Ray: install the dist extra (bash scripts/bootstrap.sh --dist, "
                                  f"or pip install -e '.[dist]')") from None
    return ray


def init_config(address: str | None, num_cpus: float | None = None) -> dict:
    """``ray.init`` arguments: join ``address`` (``auto`` or ``host:port``), or with ``None`` start a
    private local cluster of ``num_cpus`` CPUs, without the dashboard."""
    common = {"log_to_driver": True, "logging_level": "warning", "namespace": "imap"}
    if address:
        return {"address": str(address), **common}
    # the object store holds the batches in flight (~66 KB a frame: ~200 MB for 12 envs x 256 steps)
    return {"address": LOCAL, "num_cpus": max(1, math.ceil(num_cpus or 1)), "include_dashboard": False,
            "object_store_memory": 512 * 1024**2, **common}


@contextlib.contextmanager
def _loopback_only() -> Iterator[None]:
    """Ray's loopback-only mode while a private local node starts (see the module docstring): the
    environment variable for the Ray processes it spawns, and Ray's constant, read once at import,
    for this process."""
    from ray._private import ray_constants

    saved_env, saved_const = os.environ.get(_LOOPBACK_ONLY), ray_constants.ENABLE_RAY_CLUSTER
    os.environ[_LOOPBACK_ONLY] = "0"
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved_const
        if saved_env is None:
            os.environ.pop(_LOOPBACK_ONLY, None)
        else:
            os.environ[_LOOPBACK_ONLY] = saved_env


def start_ray(address: str | None, num_cpus: float | None = None, what: str = "Ray") -> bool:
    """Initialise Ray (:func:`init_config`) unless it already is; returns whether this call did."""
    ray = require_ray(what)
    if ray.is_initialized():
        return False
    try:
        if address:
            ray.init(**init_config(address, num_cpus))
        else:
            with _loopback_only():
                ray.init(**init_config(None, num_cpus))
    except (ConnectionError, RuntimeError, ValueError) as err:
        raise RayUnavailableError(f"cannot connect to the Ray cluster at {address!r}: {one_line(err)} "
                                  f"(start one with `ray start --head`, see docs/scaling.md)") from None
    return True


@contextlib.contextmanager
def ray_session(address: str | None, num_cpus: float | None = None, what: str = "Ray") -> Iterator[object]:
    """Ray initialised for the block (:func:`start_ray`); shut down after it if this call started it
    (a session the caller already had is left running)."""
    started = start_ray(address, num_cpus, what)
    import ray

    try:
        yield ray
    finally:
        if started:
            ray.shutdown()


def check_cpus(ray, needed: float, what: str) -> None:
    """Fail at once, instead of waiting forever for actors that cannot be placed."""
    have = float(ray.cluster_resources().get("CPU", 0.0))
    if have < needed:
        raise RayUnavailableError(f"{what} needs {needed:g} CPUs on the Ray cluster, which has {have:g}: lower "
                                  f"env.num_workers or collector.cpus_per_worker, or add nodes (ray start --address)")


def one_line(err: BaseException) -> str:
    return " ".join(str(err).split())


def explain(err: BaseException, where: str = "a Ray worker") -> Exception:
    """A Ray task/actor failure as the error that caused it, in one line: a node without a Vulkan
    device gives :class:`~imap.sim.render.RenderDeviceError` with its install hint."""
    from imap.sim.render import RenderDeviceError

    cause = getattr(err, "cause", None)
    ip = getattr(err, "ip", None)
    text = str(getattr(err, "error_msg", None) or getattr(err, "traceback_str", None) or err)
    # the root cause: an imap render error anywhere, else the first exception (Ray may add its own
    # internal error "during handling of the above exception")
    found = _EXC_LINE.findall(text)
    render = [f for f in found if f[0].endswith("RenderDeviceError")]
    name, msg = (render or found or [(type(cause or err).__name__, one_line(cause or err))])[0]
    if ip is None:
        m = re.search(r"\bip[=:] ?([0-9][0-9.]*[0-9])", text)
        ip = m.group(1).rstrip(",") if m else None
    at = f"{where} on node {ip}" if ip else where
    if isinstance(cause, RenderDeviceError) or name.endswith("RenderDeviceError"):
        return RenderDeviceError(f"{at}: {str(cause) if isinstance(cause, RenderDeviceError) else msg}")
    if isinstance(cause, (ValueError, FileNotFoundError)):
        return type(cause)(f"{at}: {cause}")
    return RuntimeError(f"{at} failed: {name}: {msg}")


def _telling_failure(ray, actors: list, err: BaseException) -> BaseException:
    """Of several failed actors, one whose error says why. When every worker fails to start, the
    first failure to reach us may be a worker that *aborted* after raising (SAPIEN aborts at exit after
    a failed Vulkan start): its ``ActorDiedError`` has no cause, while the others' carry the error."""
    from imap.faults import says_why

    if says_why(err):
        return err
    for actor in actors:
        try:
            ray.get(actor.__ray_ready__.remote(), timeout=30)
        except ray.exceptions.RayError as e:
            if says_why(e):
                return e
        except Exception:  # noqa: BLE001 (a timeout or a handle that cannot be asked: keep the first)
            continue
    return err


class RayEnvWorker(Collector):
    """TorchRL's single-process ``Collector`` as one Ray actor. Ray prefixes an actor's log lines with
    its ``repr``; the collector's own is a multi-line dump of its env and policy."""

    def __init__(self, *args, **kwargs):
        # An env that cannot be built (no Vulkan device) is kept as this actor's answer to every
        # call instead of ending the actor: SAPIEN aborts the process at exit after a failed Vulkan
        # start, which Ray then reports as an unexplained death, without the error that says why.
        self._imap_init_error = None
        try:
            super().__init__(*args, **kwargs)
        except Exception as err:  # noqa: BLE001 - re-raised by every call below
            self._imap_init_error = err

    def _imap_check(self) -> None:
        if self._imap_init_error is not None:
            raise self._imap_init_error

    def register_scheme_receiver(self, *args, **kwargs):
        self._imap_check()
        return super().register_scheme_receiver(*args, **kwargs)

    def __repr__(self) -> str:
        return "imap-env-worker"

    def imap_load_policy(self, weights: dict) -> bool:
        """Load the learner's weights (``ImapRayCollector.update_policy_weights_``) into the policy this
        worker collects with."""
        self._imap_check()
        self.policy.load_state_dict(weights)
        return True


class ImapRayCollector(RayCollector):
    """TorchRL's :class:`~torchrl.collectors.distributed.RayCollector` (one remote ``Collector`` per
    env worker, synchronous batches stacked over workers, weights sent with Ray), checked before its
    actors are placed and with a failing worker's error as one line instead of a Ray traceback.

    ``cpus`` is each worker's CPU reservation (``remote_configs``). The Ray session is joined or
    started here (:func:`start_ray`: ``address``, or a private local cluster with the workers' CPUs)
    and shut down with the collector if it was started for it.
    """

    def __init__(self, create_env_fn: list, policy, *, frames_per_batch: int, total_frames: int,
                 address: str | None, cpus: float):
        ray = require_ray("collector.backend=ray")
        self._imap_cpus = len(create_env_fn) * float(cpus)
        self._imap_owns_ray = start_ray(address, self._imap_cpus, "collector.backend=ray")
        try:
            # no TorchRL weight-sync scheme (``{}``): its default, RayWeightSyncScheme, opens an
            # unauthenticated torch.distributed TCPStore listening on every interface of the driver
            # (issue 27), and its legacy RayWeightUpdater hangs the actors in torchrl 0.15 (measured);
            # update_policy_weights_ below sends the weights through Ray's object store instead.
            super().__init__(create_env_fn, policy, frames_per_batch=frames_per_batch, total_frames=total_frames,
                             sync=True, collector_class=RayEnvWorker, remote_configs={"num_cpus": float(cpus)},
                             weight_sync_schemes={})
            self.update_policy_weights_()  # connect the weight sync now (a failing actor fails here, not later)
        except ray.exceptions.RayError as err:
            err = _telling_failure(ray, getattr(self, "_remote_collectors", []), err)
            self._imap_release()
            raise explain(err, "a Ray env worker") from None
        except BaseException:
            self._imap_release()
            raise

    def update_policy_weights_(self, *args, **kwargs) -> None:
        """Send the learner's policy weights to every env worker through Ray's object store (one
        ``ray.put``, bound like the Ray node: 127.0.0.1 for a private cluster) and wait until each has
        loaded them, so the next batch is collected with them."""
        import ray

        weights = {k: v.detach().cpu() for k, v in self.policy.state_dict().items()}
        ref = ray.put(weights)
        ray.get([c.imap_load_policy.remote(ref) for c in self.remote_collectors])

    def _imap_release(self) -> None:
        with contextlib.suppress(Exception):
            self.shutdown()
        with contextlib.suppress(Exception):
            self._runtime_lease.release()
        self._imap_stop_ray()

    def _imap_stop_ray(self) -> None:
        import ray

        if getattr(self, "_imap_owns_ray", False) and ray.is_initialized():
            ray.shutdown()
        self._imap_owns_ray = False

    def shutdown(self, timeout: float | None = None, shutdown_ray: bool = False) -> None:
        super().shutdown(timeout=timeout, shutdown_ray=shutdown_ray)
        self._imap_stop_ray()

    def add_collectors(self, *args, **kwargs):
        import ray

        check_cpus(ray, self._imap_cpus, f"collector.backend=ray with {len(args[0])} env workers")
        return super().add_collectors(*args, **kwargs)

    def iterator(self):
        import ray

        try:
            yield from super().iterator()
        except ray.exceptions.RayError as err:  # (a worker died mid-run: report the one that says why)
            raise explain(_telling_failure(ray, getattr(self, "_remote_collectors", []), err),
                          "a Ray env worker") from None
