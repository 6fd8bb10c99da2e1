"""Many plans in lockstep: their simulator calls merged into shared launches (``plan.plan_many``).

``run(jobs)`` runs each job (a callable: one plan, or one whole ``muscleplan run``) in its own
thread, **one thread at a time**: a job runs until it asks its simulator for a rollout, then
the next job runs. When every job has asked (or finished), the requests of one shape (muscle
and body counts, kernel variant, device, time step, activation dynamics, step count, control
segments, recording) go to ``sim.SharedSimulator`` as one launch, with each candidate's own
model (users of different strength or size), and every job gets its rows back. The host work
of the jobs is as sequential as it would be one plan after another; what is shared is the
simulator: one launch (and one copy each way) per round instead of one per plan, which is
what a GPU needs to be busy (a plan alone launches about a thousand candidates at a time).
Row-parallel host functions wrapped with ``rows`` (the refinement's batched static
optimisation, ``plan.refine.box_quadratic``) are shared the same way: one NumPy call on the
stacked rows of every job instead of one per job.

Identity. A job sees exactly what it would see alone: the shared kernel runs the one-model
kernel's per-candidate function (``sim.SharedSimulator``), so its rollouts are bit for bit the
same (a shared host call's rows too), and since its control flow depends only on them, so is
its plan. The one exception is a
plan stopped by its seconds budget; for that, a job's clock (``now``) counts only its own time:
the time it ran, plus its share (by candidates) of each launch it took part in. Running one
thread at a time also keeps what is not thread-safe safe (Warp's kernel loading, NumPy's
random generators, ``sys.stdout``: each job keeps its own, swapped in while it runs).
"""

from __future__ import annotations

import dataclasses
import functools
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import numpy as np

_local = threading.local()


def now() -> float:
    """The plan's clock [s]: ``time.perf_counter()``, or in a lockstep job the time that job
    has spent (module docstring), so that its seconds budgets mean what they mean alone."""
    job = getattr(_local, "job", None)
    return time.perf_counter() if job is None else job.clock()


def current() -> _Coordinator | None:
    """The coordinator of the lockstep run this thread is a job of, else None."""
    job = getattr(_local, "job", None)
    return None if job is None else job.coordinator


class _Aborted(BaseException):
    """Raised in a job blocked on a rollout when the run is interrupted."""


@dataclasses.dataclass(eq=False)
class _Job:
    coordinator: _Coordinator
    index: int
    work: Callable[[], Any]
    go: threading.Semaphore = dataclasses.field(default_factory=lambda: threading.Semaphore(0))
    stdout: Any = None
    stderr: Any = None
    spent: float = 0.0
    resumed: float = 0.0
    request: tuple | None = None
    reply: Any = None
    result: Any = None
    error: BaseException | None = None
    done: bool = False
    running: bool = False
    cancelled: bool = False

    def clock(self) -> float:
        return self.spent + (time.perf_counter() - self.resumed)

    def main(self) -> None:
        _local.job = self
        self.go.acquire()
        try:
            if self.cancelled:
                raise self.reply
            self.result = self.work()
        except BaseException as exc:  # noqa: BLE001 - handed to the caller of run
            self.error = exc
        finally:
            self.done = True
            self.coordinator.yielded.release()

    def wait_for_reply(self):
        """Hand the turn back to the coordinator until this job's request is answered."""
        self.coordinator.yielded.release()
        self.go.acquire()
        reply, self.reply = self.reply, None
        if isinstance(reply, BaseException):
            raise reply
        return reply


class Client:
    """What a lockstep job's planner uses as its simulator (``sim.Simulator``'s face: ``rollout``,
    ``model``, ``dt``, ``activation_dynamics``, ``device``, ``profile``)."""

    def __init__(self, coordinator: _Coordinator, model, *, device: str, dt: float, activation_dynamics: bool):
        from muscleplan import sim
        from muscleplan.sim.simulator import device_for

        self.device = str(device_for(device, dt))
        self.coordinator, self.model = coordinator, model
        self.dt, self.activation_dynamics = float(dt), bool(activation_dynamics)
        self.profile = {field: 0 if field in ("calls", "candidates") else 0.0 for field in sim.PROFILE_FIELDS}
        self.shape = (model.nmuscle, model.nbody, _variant(model), self.device, self.dt, self.activation_dynamics)

    def rollout(self, q, qd, activation, control, steps: int, *, record_every: int = 0):
        """``sim.Simulator.rollout``, in a shared launch (checked here, so that a bad request
        fails in its own job)."""
        from muscleplan.sim.simulator import check_rollout

        job = getattr(_local, "job", None)
        if job is None or job.coordinator is not self.coordinator:
            raise RuntimeError("a lockstep simulator used outside its own run")
        checked = check_rollout(self.model.nmuscle, q, qd, activation, control, steps, record_every)
        key = ("rollout", self.shape, int(steps), checked[3].shape[1], int(record_every))
        job.request = (key, (self, checked), len(checked[0]))
        return job.wait_for_reply()


def _variant(model):
    from muscleplan.sim import arrays

    return arrays.model_variant(model)


class _Coordinator:
    def __init__(self):
        self.yielded = threading.Semaphore(0)
        self.models: dict[tuple, list] = {}  # shape -> models, a slot per client
        self.slots: dict[int, tuple[tuple, int]] = {}  # id(client) -> (shape, slot)
        self.simulators: dict[tuple, tuple[int, Any]] = {}  # shape -> (models in it, SharedSimulator)
        self.launches = 0
        self.candidates = 0
        self.host_calls = 0

    def client(self, model, *, device: str = "cpu", dt: float = 1e-3, activation_dynamics: bool = False) -> Client:
        out = Client(self, model, device=device, dt=dt, activation_dynamics=activation_dynamics)
        models = self.models.setdefault(out.shape, [])
        self.slots[id(out)] = (out.shape, len(models))
        models.append(model)
        return out

    def _simulator(self, shape):
        from muscleplan import sim

        models = self.models[shape]
        have = self.simulators.get(shape)
        if have is None or have[0] != len(models):  # a model joined since: the array of models again
            *_, device, dt, dynamics = shape
            have = (len(models), sim.SharedSimulator(models, device=device, dt=dt, activation_dynamics=dynamics))
            self.simulators[shape] = have
        return have[1]

    def serve(self, jobs: list[_Job]) -> None:
        """One call per request key for every job waiting with a request: one launch per
        rollout shape, one call per row-parallel function (``rows``)."""
        groups: dict[tuple, list[_Job]] = {}
        for job in jobs:
            groups.setdefault(job.request[0], []).append(job)
        for key, members in groups.items():
            sizes = [job.request[2] for job in members]
            clock = time.perf_counter()
            if key[0] == "rollout":
                replies, shares = self._launch(key, members, sizes)
            else:
                replies, shares = _call_rows(key[1], [job.request[1] for job in members], sizes), None
                self.host_calls += 1
            seconds = time.perf_counter() - clock
            total = sum(sizes)
            for job, n, reply in zip(members, sizes, replies):
                job.spent += n / total * seconds
                if shares is not None:
                    profile = job.request[1][0].profile
                    for field, value in shares.items():
                        profile[field] += n / total * value
                    profile["calls"] += 1
                    profile["candidates"] += n
                job.reply, job.request = reply, None

    def _launch(self, key, members, sizes):
        """The members' rollouts as one launch: each one's rows, and the launch's profile."""
        _, shape, steps, _, record_every = key
        simulator = self._simulator(shape)
        parts = [job.request[1][1] for job in members]
        index = np.concatenate([np.full(n, self.slots[id(job.request[1][0])][1]) for job, n in zip(members, sizes)])
        before = dict(simulator.profile)
        out = simulator.rollout(
            *(np.concatenate([part[k] for part in parts]) for k in range(4)), steps,
            model_index=index, record_every=record_every,
        )  # fmt: skip
        self.launches += 1
        self.candidates += int(sum(sizes))
        bounds = np.cumsum([0, *sizes])
        replies = [out.take(slice(lo, hi)) for lo, hi in zip(bounds[:-1], bounds[1:])]
        fields = ("to_device_s", "simulate_s", "to_host_s")
        return replies, {field: simulator.profile[field] - before[field] for field in fields}


def rows(fn: Callable) -> Callable:
    """``fn(*arrays, **options)``, which returns an array or a tuple of arrays whose every row
    (axis 0) depends only on the same row of each input array, made shareable: in a lockstep
    job, the calls of every job of a round with the same ``fn``, options and row shapes are
    made as one call on their stacked rows (host work shared, as launches are; the caller's
    rows come back bit for bit as from its own call when ``fn`` is row-parallel in that
    strong sense: tested for ``plan.refine.box_quadratic``). Outside a lockstep run: ``fn``."""

    @functools.wraps(fn)
    def shared(*arrays, **options):
        job = getattr(_local, "job", None)
        if job is None:
            return fn(*arrays, **options)
        arrays = tuple(np.asarray(a) for a in arrays)
        key = ("rows", fn, tuple((a.shape[1:], a.dtype.str) for a in arrays), tuple(sorted(options.items())))
        job.request = (key, (arrays, options), len(arrays[0]))
        return job.wait_for_reply()

    return shared


def _call_rows(fn, payloads, sizes) -> list:
    options = payloads[0][1]
    stacked = [np.concatenate([arrays[k] for arrays, _ in payloads]) for k in range(len(payloads[0][0]))]
    out = fn(*stacked, **options)
    bounds = np.cumsum([0, *sizes])
    cut = [slice(lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:])]
    if isinstance(out, tuple):
        return [tuple(part[c] for part in out) for c in cut]
    return [out[c] for c in cut]


def stream(work: Sequence[Callable[[], Any]], *, stats: dict | None = None) -> Iterator[tuple[int, Any]]:
    """Run every callable of ``work`` as a lockstep job (module docstring), yielding (index,
    result) as each job finishes (the exception it raised in place of its result). The jobs
    advance only while the generator is being advanced; closing it early (or an interrupt)
    stops the jobs still running: those waiting for a rollout get ``KeyboardInterrupt`` (on an
    interrupt) or ``_Aborted`` raised there. ``stats`` (optional dict) gets the number of
    shared launches, of candidates simulated and of shared host calls (``rows``), kept up to
    date."""
    coordinator = _Coordinator()
    jobs = [_Job(coordinator, k, w) for k, w in enumerate(work)]
    for job in jobs:
        job.stdout, job.stderr = sys.stdout, sys.stderr
        threading.Thread(target=job.main, name=f"muscleplan-lockstep-{job.index}", daemon=True).start()
    live = list(jobs)
    try:
        while live:
            for job in live:
                _turn(job)
            finished = [job for job in live if job.done]
            live = [job for job in live if not job.done]
            if live:
                coordinator.serve(live)
            if stats is not None:
                stats.update(
                    launches=coordinator.launches, candidates=coordinator.candidates, host_calls=coordinator.host_calls
                )
            for job in finished:
                yield job.index, job.error if job.error is not None else job.result
    except BaseException as exc:  # interrupted, closed early (or a bug here): stop every job, then re-raise
        _stop(jobs, KeyboardInterrupt if isinstance(exc, KeyboardInterrupt) else _Aborted)
        raise


def run(work: Sequence[Callable[[], Any]], *, stats: dict | None = None) -> list:
    """``stream`` to the end: the results in the order of ``work``."""
    results = [None] * len(work)
    for index, result in stream(work, stats=stats):
        results[index] = result
    return results


def _stop(jobs: list[_Job], error: type[BaseException]) -> None:
    """End every job: one not started never starts; one waiting for a rollout gets ``error``
    raised there (a CLI job then cleans up as on Ctrl-C); the one running when the run was
    interrupted is first let run to its next rollout."""
    for job in jobs:
        if job.running:
            job.coordinator.yielded.acquire()
            job.running = False
        for _ in range(100):  # a job that catches the error and asks again gets it again
            if job.done:
                break
            job.cancelled = True
            job.reply = error()
            _turn(job)


def _turn(job: _Job) -> None:
    """Let ``job`` run (with its own stdout and stderr) until it asks for a rollout or ends."""
    saved = sys.stdout, sys.stderr
    sys.stdout, sys.stderr = job.stdout, job.stderr
    job.resumed = time.perf_counter()
    job.running = True
    job.go.release()
    try:
        job.coordinator.yielded.acquire()
        job.running = False
    finally:
        job.spent += time.perf_counter() - job.resumed
        job.stdout, job.stderr = sys.stdout, sys.stderr
        sys.stdout, sys.stderr = saved
