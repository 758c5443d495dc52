"""Ray for flightrl's parallel work: `flightrl reproduce`'s trials and `flightrl ingest`'s flights.

Both start (or join) Ray the same way, so it lives here once: quietly (no dashboard, no worker output
forwarded to the terminal, Ray's own logging at warnings only), and a Ray that cannot start is one
ConfigError line whose fix the caller words (each command has its own way round it).
"""

from __future__ import annotations

from flightrl.errors import ConfigError, reason

RAY_FIX = "run again when the machine is less loaded, or pass --address of a running Ray cluster"


def start_ray(address: str | None, num_cpus: int | None, *, fix: str = RAY_FIX) -> bool:
    """Start (or join) Ray quietly; False when the caller had it running already (then we leave it up)."""
    import logging

    import ray

    if ray.is_initialized():
        return False
    try:
        if address:
            ray.init(address=address, log_to_driver=False, logging_level=logging.WARNING)
        else:
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
    except Exception as err:  # noqa: BLE001 - Ray raises a bare Exception for a startup timeout
        # e.g. "The current node timed out during startup" (Ray waits 30 s for its raylet) on an overloaded machine
        raise ConfigError(f"Ray did not start ({reason(err)})", where=address or "local Ray", fix=fix) from err
    return True


def task_failure(err: BaseException) -> str:
    """A Ray task's failure as one phrase: a dead worker says so (Ray's text for it runs to many lines)."""
    import ray.exceptions as rex

    if isinstance(err, rex.OutOfMemoryError):
        return "its Ray worker was killed for lack of memory"
    if isinstance(err, rex.WorkerCrashedError | rex.LocalRayletDiedError | rex.NodeDiedError):
        return "its Ray worker died (a crash in native code, or killed from outside)"
    if isinstance(err, rex.RayTaskError):  # the task raised: the cause, not Ray's traceback around it
        cause = getattr(err, "cause", None)
        if cause is not None:
            return f"{type(cause).__name__}: {reason(cause)}"
    return f"{type(err).__name__}: {reason(err)}"
